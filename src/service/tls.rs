//! TLS termination for `ttt serve --tls-cert FILE --tls-key FILE`.
//!
//! The certificate file is PEM: the server's certificate first, then any intermediates (the
//! chain a client needs to reach its root). The key file is PEM too, PKCS#8 (`BEGIN PRIVATE
//! KEY`), PKCS#1 RSA (`BEGIN RSA PRIVATE KEY`) or SEC1 EC (`BEGIN EC PRIVATE KEY`). Both are
//! read once, at start-up: a file that cannot be read, holds no certificate or key, or a key
//! that is not the certificate's is refused there, naming the file.
//!
//! The crypto is rustls with the `ring` provider; TLS 1.2 and 1.3, ALPN `http/1.1` (the
//! server speaks HTTP/1 only). The handshake itself runs in [`super::server`], under
//! [`super::limits::TLS_HANDSHAKE_TIMEOUT`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::TlsAcceptor;

/// The certificate chain and key `ttt serve` terminates TLS with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// PEM: the server's certificate, then its intermediates.
    pub cert: PathBuf,
    /// PEM: the certificate's private key.
    pub key: PathBuf,
}

/// The acceptor for `files`, checked: both read and parsed, the key the certificate's.
///
/// # Errors
/// When a file cannot be read or holds nothing usable, or the key does not match the
/// certificate; the message names the file and the option.
pub fn acceptor(files: &TlsFiles) -> anyhow::Result<TlsAcceptor> {
    let chain = read_chain(&files.cert)?;
    let key = read_key(&files.key)?;
    let mut config = rustls::ServerConfig::builder_with_provider(crypto_provider())
        .with_safe_default_protocol_versions()
        .context("the TLS protocol versions")?
        .with_no_client_auth()
        .with_single_cert(chain, key)
        .map_err(|e| match e {
            rustls::Error::InconsistentKeys(_) => anyhow::anyhow!(
                "--tls-key {} is not the key of the certificate in --tls-cert {}",
                files.key.display(),
                files.cert.display()
            ),
            e => anyhow::anyhow!(
                "--tls-cert {} with --tls-key {}: {e}",
                files.cert.display(),
                files.key.display()
            ),
        })?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(TlsAcceptor::from(Arc::new(config)))
}

/// The crypto of every TLS connection, the server's and `ttt remote`'s: rustls's *ring*
/// provider (X25519 and the NIST curves, AES-GCM and ChaCha20-Poly1305).
///
/// rustls deprecates it for lacking post-quantum key exchange, which only its aws-lc-rs
/// provider has; that one needs cmake and NASM to build, and the service's tokens and data
/// do not need secrecy for decades, so *ring* it is until it gains a hybrid group.
#[allow(deprecated)]
pub fn crypto_provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn read(option: &str, path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {option} {}", path.display()))
}

fn read_chain(path: &Path) -> anyhow::Result<Vec<CertificateDer<'static>>> {
    let pem = read("--tls-cert", path)?;
    let chain = CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("--tls-cert {}: not PEM ({e})", path.display()))?;
    if chain.is_empty() {
        bail!(
            "--tls-cert {} holds no PEM certificate (-----BEGIN CERTIFICATE-----)",
            path.display()
        );
    }
    Ok(chain)
}

fn read_key(path: &Path) -> anyhow::Result<PrivateKeyDer<'static>> {
    let pem = read("--tls-key", path)?;
    PrivateKeyDer::from_pem_slice(&pem).map_err(|e| match e {
        rustls::pki_types::pem::Error::NoItemsFound => anyhow::anyhow!(
            "--tls-key {} holds no PEM private key (PKCS#8, RSA or EC)",
            path.display()
        ),
        e => anyhow::anyhow!("--tls-key {}: not a PEM private key ({e})", path.display()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(dir: &Path, name: &str) -> TlsFiles {
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = rcgen::CertificateParams::new(vec!["localhost".into()])
            .unwrap()
            .self_signed(&key)
            .unwrap();
        let files = TlsFiles {
            cert: dir.join(format!("{name}.crt")),
            key: dir.join(format!("{name}.key")),
        };
        std::fs::write(&files.cert, cert.pem()).unwrap();
        std::fs::write(&files.key, key.serialize_pem()).unwrap();
        files
    }

    fn refused(files: &TlsFiles) -> String {
        format!("{:#}", acceptor(files).err().expect("refused"))
    }

    #[test]
    fn a_certificate_and_its_key_are_accepted() {
        let dir = tempfile::tempdir().unwrap();
        acceptor(&pair(dir.path(), "a")).unwrap();
    }

    #[test]
    fn missing_empty_swapped_and_mismatched_files_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let a = pair(dir.path(), "a");
        let b = pair(dir.path(), "b");
        let missing = TlsFiles {
            cert: dir.path().join("nope.crt"),
            key: a.key.clone(),
        };
        let msg = refused(&missing);
        assert!(
            msg.contains("cannot read --tls-cert") && msg.contains("nope.crt"),
            "{msg}"
        );
        let empty = dir.path().join("empty.pem");
        std::fs::write(&empty, "not a certificate\n").unwrap();
        let msg = refused(&TlsFiles {
            cert: empty.clone(),
            key: a.key.clone(),
        });
        assert!(msg.contains("holds no PEM certificate"), "{msg}");
        let msg = refused(&TlsFiles {
            cert: a.cert.clone(),
            key: empty,
        });
        assert!(msg.contains("holds no PEM private key"), "{msg}");
        // The certificate given as the key: a PEM file, but no key in it.
        let msg = refused(&TlsFiles {
            cert: a.cert.clone(),
            key: a.cert.clone(),
        });
        assert!(
            msg.contains("--tls-key") && msg.contains("no PEM private key"),
            "{msg}"
        );
        let msg = refused(&TlsFiles {
            cert: a.cert.clone(),
            key: b.key.clone(),
        });
        assert!(msg.contains("is not the key of the certificate"), "{msg}");
    }
}
