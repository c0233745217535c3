//! The router served over HTTP/1.1 on the bound socket through hyper's own connection, since
//! `axum::serve` cannot give the request headers a read timeout. The shutdown is the one
//! `axum::serve` had: on the signal no new connection is accepted, requests in flight finish,
//! idle connections close, and [`serve`] returns once every connection has ended.
//!
//! With `--tls-cert/--tls-key` every connection is TLS ([`super::tls`]). Each handshake runs in
//! the connection's own task, so a slow one delays nobody else, and has
//! [`TLS_HANDSHAKE_TIMEOUT`] to finish: a client that stalls (or never starts) is dropped then,
//! as one that stalls in its request headers is, and the drain abandons handshakes still under
//! way rather than wait for them. A failed handshake is logged at debug and dropped. A client that speaks plain HTTP to the TLS port gets a plain 400 saying to use
//! `https://`, rather than a closed connection it cannot explain.
//!
//! Every request gets the [`Connection`] it came on and the [`Client`] worked out from it (and
//! from a trusted proxy's headers) in its extensions.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::Request;
use hyper::body::Incoming;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::{GracefulShutdown, Watcher};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio_rustls::TlsAcceptor;
use tower::ServiceExt;

use super::client::{Client, Connection, TrustedProxies};
use super::limits::{HEADER_READ_TIMEOUT, TLS_HANDSHAKE_TIMEOUT};

/// What a connection is served with.
#[derive(Clone)]
struct Serving {
    builder: http1::Builder,
    app: Router,
    tls: Option<TlsAcceptor>,
    trusted: Arc<TrustedProxies>,
}

/// Serves `app` on `listener` until `shutdown` resolves, then drains (see the module): over
/// TLS with `tls`, believing forwarded headers from the `trusted` peers only.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    tls: Option<TlsAcceptor>,
    trusted: TrustedProxies,
    shutdown: impl Future<Output = ()> + Send + 'static,
) {
    let mut builder = http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(HEADER_READ_TIMEOUT);
    let serving = Serving {
        builder,
        app,
        tls,
        trusted: Arc::new(trusted),
    };
    let graceful = GracefulShutdown::new();
    // Handshakes still under way when the drain starts are abandoned: no request of theirs
    // is in flight.
    let (stopping, _) = tokio::sync::watch::channel(false);
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let (stream, remote) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) => {
                    accept_failed(e).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        // Watched from the accept on, so that the drain waits for this task.
        let watcher = graceful.watcher();
        let serving = serving.clone();
        let mut stop = stopping.subscribe();
        tokio::spawn(async move {
            let Some(tls) = serving.tls.clone() else {
                let connection = Connection {
                    peer: remote,
                    tls: false,
                };
                return serving
                    .connection(TokioIo::new(stream), connection, watcher)
                    .await;
            };
            let handshake = tokio::time::timeout(TLS_HANDSHAKE_TIMEOUT, handshake(&tls, stream));
            let handshake = tokio::select! {
                done = handshake => done,
                _ = stop.wait_for(|stopping| *stopping) => return,
            };
            match handshake {
                Ok(Ok(Some(stream))) => {
                    let connection = Connection {
                        peer: remote,
                        tls: true,
                    };
                    serving
                        .connection(TokioIo::new(stream), connection, watcher)
                        .await;
                }
                Ok(Ok(None)) => tracing::debug!(%remote, "plain HTTP on the TLS port"),
                Ok(Err(e)) => tracing::debug!(%remote, error = %e, "TLS handshake failed"),
                Err(_) => tracing::debug!(%remote, "TLS handshake timed out"),
            }
        });
    }
    drop(listener);
    stopping.send_replace(true);
    graceful.shutdown().await;
}

impl Serving {
    /// Serves HTTP/1 on `io` until it closes (or the drain closes it).
    async fn connection<I>(self, io: I, connection: Connection, watcher: Watcher)
    where
        I: hyper::rt::Read + hyper::rt::Write + Unpin + Send + 'static,
    {
        let trusted = self.trusted;
        let app = self.app.map_request(move |mut request: Request<Incoming>| {
            let client = Client::of(connection, request.headers(), &trusted);
            request.extensions_mut().insert(connection);
            request.extensions_mut().insert(client);
            request
        });
        let served = self
            .builder
            .serve_connection(io, TowerToHyperService::new(app));
        if let Err(e) = watcher.watch(served).await {
            tracing::debug!(remote = %connection.peer, error = %e, "connection ended with an error");
        }
    }
}

/// The TLS handshake on `stream`; `None` when the client spoke plain HTTP instead, which has
/// been answered with a 400.
async fn handshake(
    tls: &TlsAcceptor,
    mut stream: TcpStream,
) -> std::io::Result<Option<tokio_rustls::server::TlsStream<TcpStream>>> {
    // Every TLS connection opens with a handshake record (content type 22); a request line
    // starts with a letter.
    const HANDSHAKE_RECORD: u8 = 0x16;
    let mut first = [0u8; 1];
    if stream.peek(&mut first).await? == 1 && first[0] != HANDSHAKE_RECORD {
        answer_plain_http(&mut stream).await?;
        return Ok(None);
    }
    tls.accept(stream).await.map(Some)
}

/// A 400 in plain HTTP to a client that sent a plain request to the TLS port. Its request
/// head is read first (up to a limit): closing a socket with unread bytes resets it, and the
/// client would lose the answer.
async fn answer_plain_http(stream: &mut TcpStream) -> std::io::Result<()> {
    const HEAD_LIMIT: usize = 16 << 10;
    let mut head = Vec::new();
    let mut buf = [0u8; 2048];
    while head.len() < HEAD_LIMIT && !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = stream.read(&mut buf).await?;
        if n == 0 {
            return Ok(());
        }
        head.extend_from_slice(&buf[..n]);
    }
    let body = "This server speaks HTTPS only: use an https:// URL.\n";
    let answer = format!(
        "HTTP/1.1 400 Bad Request\r\nContent-Type: text/plain; charset=utf-8\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(answer.as_bytes()).await?;
    stream.shutdown().await
}

/// After a failed accept: a connection that went away before it was accepted is nobody's
/// concern; anything else (out of file descriptors, most likely) is logged, and accepting
/// pauses for a second so that connections ending meanwhile can free some.
async fn accept_failed(e: std::io::Error) {
    use std::io::ErrorKind;
    if matches!(
        e.kind(),
        ErrorKind::ConnectionRefused | ErrorKind::ConnectionAborted | ErrorKind::ConnectionReset
    ) {
        return;
    }
    tracing::error!(error = %e, "accept failed");
    tokio::time::sleep(Duration::from_secs(1)).await;
}

/// Raises this process's soft limit of open files to its hard limit: every connection, staged
/// upload and database file is a descriptor, and the usual soft default of 1024 is reached by
/// a few hundred slow clients. Returns the soft limit in force afterwards (`None`: unlimited).
///
/// # Errors
/// When the kernel refuses the new limit.
#[cfg(unix)]
pub fn raise_open_files_limit() -> std::io::Result<Option<u64>> {
    use rustix::process::{Resource, Rlimit, getrlimit, setrlimit};
    // Where the hard limit is "unlimited", the kernel still refuses more than its own maximum.
    const CEILING: u64 = 1 << 20;
    let limit = getrlimit(Resource::Nofile);
    let wanted = limit.maximum.unwrap_or(CEILING);
    match limit.current {
        Some(current) if current < wanted => {
            setrlimit(
                Resource::Nofile,
                Rlimit {
                    current: Some(wanted),
                    maximum: limit.maximum,
                },
            )?;
            Ok(Some(wanted))
        }
        current => Ok(current),
    }
}

/// Elsewhere there is no such limit to raise.
///
/// # Errors
/// Never.
#[cfg(not(unix))]
pub fn raise_open_files_limit() -> std::io::Result<Option<u64>> {
    Ok(None)
}
