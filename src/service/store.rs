//! Content-addressed storage of uploaded snapshot and catalogue files.
//!
//! An upload goes through three steps, and only the last makes it visible:
//!
//! 1. [`Store::stage`] streams the request body into a new file under `incoming/`, hashing it
//!    (SHA-256) on the way, and fsyncs it. The body is never held in memory whole: chunks pass
//!    through a bounded channel to a blocking writer thread, so at most [`CHANNEL_CHUNKS`] chunks
//!    (plus the one being received) are in memory at any time, and a slow disk slows the sender
//!    down instead of filling memory.
//! 2. The staged file is validated ([`super::validate`]: [`validate_upload`] and, once every
//!    part of a multi-file set is in, [`validate_upload_parts`]; re-exported here). It is
//!    blocking: call it inside `spawn_blocking`.
//! 3. [`Store::commit`] renames the file to `objects/<sha[..2]>/<sha>` and fsyncs the directory,
//!    so a committed object survives a crash. The same bytes uploaded twice are one object.
//!
//! A request body goes in as any `Stream` of `Result<Bytes, E>`: for axum,
//! `body.into_data_stream()`. [`Store::stage`] enforces its own size limit, so the route should
//! not buffer or limit the body itself beyond that.
//!
//! Whatever fails on the way removes the file: an over-long or broken body inside
//! [`Store::stage`], an invalid file when its [`Staged`] is dropped, and an interrupted process
//! when the store is next opened (everything left in `incoming/` is deleted then).

use std::fmt::Display;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};

use bytes::Bytes;
use futures_core::Stream;
use sha2::{Digest, Sha256};
use tokio::sync::mpsc;

pub use super::validate::{
    CatalogueSummary, CatalogueTag, Hdf5Tag, PartSummary, SnapshotSummary, SummaryFormat,
    validate_part, validate_parts, validate_upload, validate_upload_parts,
};

/// Body chunks queued between the receiving task and the writer thread. With HTTP frames of
/// 16–64 KiB this is at most a few MiB in memory per upload (16 MiB for 1 MiB chunks), and it is
/// deep enough that the writer rarely waits for the network or the network for the writer.
pub const CHANNEL_CHUNKS: usize = 16;

/// The writer thread's buffer (bytes): small chunks are gathered into writes of this size;
/// larger ones go to the file directly.
const WRITE_BUF_BYTES: usize = 1 << 20;

/// Everything that can go wrong storing an upload.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The body is longer than the limit given to [`Store::stage`] (bytes).
    #[error("the upload is larger than the limit of {limit} bytes")]
    TooLarge {
        /// The limit that was exceeded (bytes).
        limit: u64,
    },
    /// The body stream failed (the client went away, a transfer error …).
    #[error("the upload body failed: {0}")]
    Body(String),
    /// The file is neither a valid snapshot nor a valid halo catalogue, or the parts are not
    /// one, or a name is not a SHA-256 digest.
    #[error("invalid file: {0}")]
    Invalid(String),
    /// The disk failed.
    #[error("storage I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// Uploaded files under a root: `objects/<sha[..2]>/<sha>` (complete, validated, immutable) and
/// `incoming/` (files being received; emptied at open, since anything there is an interrupted
/// upload).
///
/// One `Store` per root at a time: opening a second one on the same root deletes the first
/// one's uploads in progress.
#[derive(Debug)]
pub struct Store {
    objects: PathBuf,
    incoming: PathBuf,
}

/// A received file not yet in `objects/`: removed on drop unless committed.
#[derive(Debug)]
pub struct Staged {
    path: PathBuf,
    sha256: String,
    bytes: u64,
    /// Set once the file has been moved to `objects/` by [`Store::commit`].
    committed: bool,
}

/// A file in `objects/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoredObject {
    /// SHA-256 of the content, 64 lowercase hex digits.
    pub sha256: String,
    /// Size (bytes).
    pub bytes: u64,
    /// Where the object is.
    pub path: PathBuf,
}

/// A message to the writer thread. The channel closing without [`Msg::Finish`] means the upload
/// was abandoned (an error, or the receiving future was dropped), and the file is removed.
enum Msg {
    Chunk(Bytes),
    Finish,
}

/// Why the writer thread stopped without a file.
enum WriteFailure {
    Abandoned,
    Io(std::io::Error),
}

/// Makes names in `incoming/` unique within the process (with the process ID, across processes).
static NEXT_INCOMING: AtomicU64 = AtomicU64::new(0);

impl Store {
    /// Opens (creating if needed) the store at `root`, and deletes everything in `incoming/`.
    ///
    /// # Errors
    /// [`StoreError::Io`] when the directories cannot be created or emptied.
    pub fn open(root: &Path) -> Result<Self, StoreError> {
        let objects = root.join("objects");
        let incoming = root.join("incoming");
        fs::create_dir_all(&objects)?;
        fs::create_dir_all(&incoming)?;
        for entry in fs::read_dir(&incoming)? {
            let entry = entry?;
            if entry.file_type()?.is_dir() {
                fs::remove_dir_all(entry.path())?;
            } else {
                fs::remove_file(entry.path())?;
            }
        }
        Ok(Self { objects, incoming })
    }

    /// Streams `body` into a new file under `incoming/`, hashing as it goes, and fsyncs it.
    /// More than `limit` bytes → [`StoreError::TooLarge`] (file removed). Any stream error →
    /// [`StoreError::Body`] (file removed). If the returned future is dropped before it
    /// completes (the client went away and the handler was cancelled), the file is removed
    /// then and the writer thread stops at its next chunk. Creating the file is the only
    /// blocking call made on the caller's task.
    ///
    /// # Errors
    /// As above, and [`StoreError::Io`] when the file cannot be created, written or synced.
    pub async fn stage<S, E>(&self, mut body: S, limit: u64) -> Result<Staged, StoreError>
    where
        S: Stream<Item = Result<Bytes, E>> + Send + Unpin,
        E: Display,
    {
        let (path, file) = self.create_incoming()?;
        // Removes the file on every early return, and if this future is dropped at any await
        // (the writer thread would otherwise finish and leave the file behind).
        let mut staged = Staged {
            path,
            sha256: String::new(),
            bytes: 0,
            committed: false,
        };
        let (tx, rx) = mpsc::channel::<Msg>(CHANNEL_CHUNKS);
        let writer_path = staged.path.clone();
        let writer = tokio::task::spawn_blocking(move || write_incoming(file, &writer_path, rx));

        let mut received = 0u64;
        let outcome = loop {
            let next = std::future::poll_fn(|cx| Pin::new(&mut body).poll_next(cx)).await;
            match next {
                None => break Ok(()),
                Some(Err(e)) => break Err(StoreError::Body(e.to_string())),
                Some(Ok(chunk)) => {
                    received += chunk.len() as u64;
                    if received > limit {
                        break Err(StoreError::TooLarge { limit });
                    }
                    if !chunk.is_empty() && tx.send(Msg::Chunk(chunk)).await.is_err() {
                        // The writer has stopped on an I/O error, reported below.
                        break Ok(());
                    }
                }
            }
        };
        if outcome.is_ok() {
            // Fails only when the writer has stopped already; its result says why.
            let _ = tx.send(Msg::Finish).await;
        }
        drop(tx);
        let written = writer.await;
        match (outcome, written) {
            (Ok(()), Ok(Ok((sha256, bytes)))) => {
                staged.sha256 = sha256;
                staged.bytes = bytes;
                Ok(staged)
            }
            (Err(e), Ok(_)) => Err(e),
            (Ok(()), Ok(Err(WriteFailure::Io(e)))) => Err(StoreError::Io(e)),
            (Ok(()), Ok(Err(WriteFailure::Abandoned))) => Err(StoreError::Io(
                std::io::Error::other("the writer stopped before the end of the upload"),
            )),
            (_, Err(join)) => Err(StoreError::Io(std::io::Error::other(format!(
                "the writer thread failed: {join}"
            )))),
        }
    }

    /// Moves a staged file to `objects/` under its hash (an atomic rename, then an fsync of the
    /// directory; the file itself was synced by [`Store::stage`]). If the object exists already
    /// it is kept and the staged copy removed. Blocking, but only for a rename and two small
    /// fsyncs.
    ///
    /// # Errors
    /// [`StoreError::Io`] when the rename or a sync fails. Before the rename the staged file is
    /// then removed; after it (only the directory fsync is left) the object stays, and staging
    /// the same bytes again finds it.
    pub fn commit(&self, mut staged: Staged) -> Result<StoredObject, StoreError> {
        let dest = self.object_path(&staged.sha256);
        let object = StoredObject {
            sha256: staged.sha256.clone(),
            bytes: staged.bytes,
            path: dest.clone(),
        };
        if dest.is_file() {
            // `staged` is dropped here, which removes its file.
            return Ok(object);
        }
        let dir = dest.parent().unwrap_or(&self.objects);
        if !dir.is_dir() {
            fs::create_dir_all(dir)?;
            sync_dir(&self.objects)?;
        }
        // Objects are immutable: a stray write by hand fails instead of corrupting one.
        let mut perms = fs::metadata(&staged.path)?.permissions();
        perms.set_readonly(true);
        fs::set_permissions(&staged.path, perms)?;
        fs::rename(&staged.path, &dest)?;
        staged.committed = true;
        sync_dir(dir)?;
        Ok(object)
    }

    /// Where the object with this SHA-256 is (or would be).
    ///
    /// # Panics
    /// When `sha256` is not 64 lowercase hex digits (hashes come from this store; check names
    /// from elsewhere with [`Store::contains`]).
    pub fn object_path(&self, sha256: &str) -> PathBuf {
        assert!(
            is_sha256_hex(sha256),
            "not a SHA-256 hex digest: {sha256:?}"
        );
        self.objects.join(&sha256[..2]).join(sha256)
    }

    /// The stored object's path, if `sha256` is a digest whose object is stored.
    pub fn existing_object(&self, sha256: &str) -> Option<PathBuf> {
        self.contains(sha256).then(|| self.object_path(sha256))
    }

    /// Whether the object is stored; `false` for anything that is not a SHA-256 hex digest.
    pub fn contains(&self, sha256: &str) -> bool {
        is_sha256_hex(sha256) && self.object_path(sha256).is_file()
    }

    /// Deletes an object no record refers to any more. Removing an object that is not there is
    /// not an error (so a retried clean-up succeeds).
    ///
    /// # Errors
    /// [`StoreError::Invalid`] when `sha256` is not a SHA-256 hex digest, [`StoreError::Io`]
    /// when the file cannot be removed.
    pub fn remove(&self, sha256: &str) -> Result<(), StoreError> {
        if !is_sha256_hex(sha256) {
            return Err(StoreError::Invalid(format!(
                "{sha256:?} is not a SHA-256 hex digest"
            )));
        }
        let path = self.object_path(sha256);
        match fs::remove_file(&path) {
            Ok(()) => Ok(sync_dir(path.parent().unwrap_or(&self.objects))?),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// The SHA-256 of every stored object (files under `objects/` with any other name are
    /// left alone).
    ///
    /// # Errors
    /// [`StoreError::Io`] when a directory cannot be read.
    pub fn list(&self) -> Result<Vec<String>, StoreError> {
        let mut out = Vec::new();
        for dir in fs::read_dir(&self.objects)? {
            let dir = dir?;
            if !dir.file_type()?.is_dir() {
                continue;
            }
            for entry in fs::read_dir(dir.path())? {
                let name = entry?.file_name();
                if let Some(name) = name.to_str()
                    && is_sha256_hex(name)
                {
                    out.push(name.to_string());
                }
            }
        }
        out.sort();
        Ok(out)
    }

    /// A new, empty file under `incoming/`.
    fn create_incoming(&self) -> Result<(PathBuf, File), StoreError> {
        loop {
            let k = NEXT_INCOMING.fetch_add(1, Ordering::Relaxed);
            let path = self
                .incoming
                .join(format!("{}-{k}.upload", std::process::id()));
            match File::options().write(true).create_new(true).open(&path) {
                Ok(f) => return Ok((path, f)),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(e.into()),
            }
        }
    }
}

impl Staged {
    /// Where the file is, under `incoming/`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// SHA-256 of the content, 64 lowercase hex digits.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }

    /// Size (bytes).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_file(&self.path);
        }
    }
}

/// The writer thread: hashes and writes every chunk until [`Msg::Finish`], then fsyncs. On any
/// other end it removes the file.
///
/// Hashing here rather than on the receiving task keeps the async runtime free, and costs
/// nothing: `write` only copies into the page cache while the kernel's write-back puts earlier
/// pages on the disk, so hashing overlaps the disk writes anyway. On a 2-core VM with SHA
/// extensions, SHA-256 alone runs at ~1.4 GB/s and a plain write + fsync of 1 GiB at ~0.6 GB/s
/// once warm; staging reaches the same 0.5–0.8 GB/s (`benches/upload.rs`), and hashing on the
/// receiving task instead measured no faster.
fn write_incoming(
    file: File,
    path: &Path,
    mut rx: mpsc::Receiver<Msg>,
) -> Result<(String, u64), WriteFailure> {
    let result = (|| {
        let mut out = BufWriter::with_capacity(WRITE_BUF_BYTES, file);
        let mut hasher = Sha256::new();
        let mut bytes = 0u64;
        loop {
            match rx.blocking_recv() {
                Some(Msg::Chunk(chunk)) => {
                    hasher.update(&chunk);
                    out.write_all(&chunk).map_err(WriteFailure::Io)?;
                    bytes += chunk.len() as u64;
                }
                Some(Msg::Finish) => break,
                None => return Err(WriteFailure::Abandoned),
            }
        }
        let file = out
            .into_inner()
            .map_err(|e| WriteFailure::Io(e.into_error()))?;
        file.sync_all().map_err(WriteFailure::Io)?;
        Ok((hex(&hasher.finalize()), bytes))
    })();
    if result.is_err() {
        // Close the channel first, so the sender stops instead of waiting on a full queue.
        rx.close();
        let _ = fs::remove_file(path);
    }
    result
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

fn is_sha256_hex(s: &str) -> bool {
    s.len() == 64 && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

/// Makes a rename or removal in `dir` durable.
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    File::open(dir)?.sync_all()?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::stream::{self, StreamExt};
    use std::sync::Arc;
    use std::sync::atomic::AtomicUsize;
    use ttt_core::snapshot::Endian;

    use crate::test_fixture::fixture;

    fn sha256_hex(bytes: &[u8]) -> String {
        hex(&Sha256::digest(bytes))
    }

    /// `bytes` as a body of `chunk`-byte pieces.
    fn body(
        bytes: &[u8],
        chunk: usize,
    ) -> impl Stream<Item = Result<Bytes, String>> + Send + Unpin + use<> {
        let chunks: Vec<_> = bytes
            .chunks(chunk)
            .map(|c| Ok(Bytes::copy_from_slice(c)))
            .collect();
        stream::iter(chunks)
    }

    fn entries(dir: &Path) -> Vec<PathBuf> {
        let mut v: Vec<_> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        v.sort();
        v
    }

    /// Every file under `dir`, recursively.
    fn files_under(dir: &Path) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for p in entries(dir) {
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
        out
    }

    fn open_store() -> (tempfile::TempDir, Store) {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        (dir, store)
    }

    fn invalid_message(r: Result<SnapshotSummary, StoreError>) -> String {
        match r {
            Err(StoreError::Invalid(m)) => m,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[tokio::test]
    async fn stage_validate_commit_and_the_same_bytes_again() {
        let (root, store) = open_store();
        let bytes = fixture("format1/snapshot_000");
        let want = sha256_hex(&bytes);

        let staged = store.stage(body(&bytes, 4099), u64::MAX).await.unwrap();
        assert_eq!(staged.sha256(), want);
        assert_eq!(staged.bytes(), bytes.len() as u64);
        assert!(staged.path().starts_with(root.path().join("incoming")));
        assert_eq!(fs::read(staged.path()).unwrap(), bytes);

        let summary = validate_part(staged.path()).unwrap();
        assert_eq!(
            (summary.format, summary.endianness),
            (SummaryFormat::Gadget(1), Endian::Little)
        );
        assert_eq!(summary.redshift, 50.0);
        assert_eq!(summary.npart, [0, 32768, 0, 0, 0, 0]);
        assert_eq!(summary.npart_total, [0, 32768, 0, 0, 0, 0]);
        assert_eq!((summary.id_bytes, summary.float_bytes), (4, 4));
        assert_eq!(summary.num_files, 1);
        assert_eq!(summary.bytes, bytes.len() as u64);
        let json = serde_json::to_value(&summary).unwrap();
        assert_eq!(json["endianness"], "little");

        let object = store.commit(staged).unwrap();
        let expected_path = root.path().join("objects").join(&want[..2]).join(&want);
        assert_eq!(object.path, expected_path);
        assert_eq!(
            (object.sha256.as_str(), object.bytes),
            (want.as_str(), 917792)
        );
        assert_eq!(fs::read(&expected_path).unwrap(), bytes);
        assert!(store.contains(&want));
        assert!(entries(&root.path().join("incoming")).is_empty());

        // The same bytes in other chunks: the same object, no second copy, nothing staged left.
        let again = store.stage(body(&bytes, 1 << 20), u64::MAX).await.unwrap();
        assert_eq!(again.sha256(), want);
        let object2 = store.commit(again).unwrap();
        assert_eq!(object2, object);
        assert_eq!(
            files_under(&root.path().join("objects")),
            vec![expected_path]
        );
        assert!(entries(&root.path().join("incoming")).is_empty());

        store.remove(&want).unwrap();
        assert!(!store.contains(&want));
        store.remove(&want).unwrap();
        assert!(matches!(store.remove("../x"), Err(StoreError::Invalid(_))));
        assert!(!store.contains("../../etc/passwd"));
    }

    #[tokio::test]
    async fn format2_big_endian_summary() {
        let (_root, store) = open_store();
        let bytes = fixture("format2/snapshot_005");
        let staged = store.stage(body(&bytes, 65536), u64::MAX).await.unwrap();
        let s = validate_part(staged.path()).unwrap();
        assert_eq!(s.format, SummaryFormat::Gadget(2));
        assert_eq!(s.redshift, 0.0);
        assert_eq!(s.npart[1], 32768);
        assert!(s.box_file_units > 0.0);
    }

    #[tokio::test]
    async fn over_limit_and_broken_bodies_leave_nothing() {
        let (root, store) = open_store();
        let incoming = root.path().join("incoming");
        let bytes = fixture("format1/snapshot_000");

        let limit = bytes.len() as u64 - 1;
        match store.stage(body(&bytes, 8192), limit).await {
            Err(StoreError::TooLarge { limit: l }) => assert_eq!(l, limit),
            other => panic!("expected TooLarge, got {other:?}"),
        }
        assert!(entries(&incoming).is_empty());
        // Exactly at the limit is fine.
        let ok = store.stage(body(&bytes, 8192), bytes.len() as u64).await;
        assert!(ok.is_ok());
        drop(ok);

        let mut chunks: Vec<Result<Bytes, String>> = bytes
            .chunks(8192)
            .map(|c| Ok(Bytes::copy_from_slice(c)))
            .collect();
        chunks.insert(50, Err("connection reset by peer".to_string()));
        match store.stage(stream::iter(chunks), u64::MAX).await {
            Err(StoreError::Body(m)) => assert!(m.contains("connection reset"), "{m}"),
            other => panic!("expected Body, got {other:?}"),
        }
        assert!(entries(&incoming).is_empty());

        // A staged file dropped without commit is removed; nothing reaches objects/.
        let staged = store.stage(body(&bytes, 8192), u64::MAX).await.unwrap();
        let path = staged.path().to_path_buf();
        assert!(path.is_file());
        drop(staged);
        assert!(!path.exists());
        assert!(entries(&incoming).is_empty());
        assert!(files_under(&root.path().join("objects")).is_empty());
    }

    #[tokio::test]
    async fn invalid_files_are_refused_and_never_committed() {
        let (root, store) = open_store();
        let good = fixture("format1/snapshot_000");
        let payload = |b: &[u8], o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());

        let truncated = good[..good.len() / 2].to_vec();
        let garbage = b"PK\x03\x04 this is a zip file, not a snapshot".repeat(100);
        // The POS record's trailing marker no longer matches its leading one.
        let mut bad_marker = good.clone();
        let pos_len = payload(&good, 264) as usize;
        let trailing = 268 + pos_len;
        assert_eq!(payload(&good, trailing) as usize, pos_len);
        bad_marker[trailing..trailing + 4].copy_from_slice(&(pos_len as u32 + 4).to_le_bytes());
        // A little-endian file whose first marker claims big-endian.
        let mut wrong_endian = good.clone();
        wrong_endian[..4].copy_from_slice(&256u32.to_be_bytes());
        // A GADGET format-1 group catalogue: a real Gadget-family file, but no snapshot.
        let catalogue = fixture("format1/fof_subhalo_tab_005");

        for (name, bytes, expect) in [
            ("truncated", truncated, "truncated"),
            ("garbage", garbage, "not a Gadget"),
            ("bad marker", bad_marker, "trailing marker"),
            ("wrong endianness", wrong_endian, "marker"),
            ("catalogue", catalogue, ""),
        ] {
            let staged = store.stage(body(&bytes, 4096), u64::MAX).await.unwrap();
            let msg = invalid_message(validate_part(staged.path()));
            assert!(msg.contains(expect), "{name}: {msg}");
            // The caller drops the staged file instead of committing it.
            drop(staged);
        }
        assert!(entries(&root.path().join("incoming")).is_empty());
        assert!(files_under(&root.path().join("objects")).is_empty());

        let empty = store.stage(body(&[], 1), u64::MAX).await.unwrap();
        assert_eq!(empty.bytes(), 0);
        let msg = invalid_message(validate_part(empty.path()));
        assert!(msg.contains("too short"), "{msg}");
    }

    #[test]
    fn open_empties_incoming() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        drop(store);
        let incoming = dir.path().join("incoming");
        fs::write(incoming.join("12345-0.upload"), b"half an upload").unwrap();
        fs::create_dir(incoming.join("stray")).unwrap();
        fs::write(incoming.join("stray/file"), b"x").unwrap();
        let object = dir.path().join("objects/ab/abcd");
        fs::create_dir_all(object.parent().unwrap()).unwrap();
        fs::write(&object, b"kept").unwrap();

        let _store = Store::open(dir.path()).unwrap();
        assert!(entries(&incoming).is_empty());
        assert_eq!(fs::read(&object).unwrap(), b"kept");
    }

    #[tokio::test]
    async fn a_cancelled_upload_leaves_nothing() {
        let (root, store) = open_store();
        let bytes = fixture("format1/snapshot_000");
        let (sent_tx, sent_rx) = tokio::sync::oneshot::channel::<()>();
        let mut sent_tx = Some(sent_tx);
        let n = bytes.len().div_ceil(8192);
        let chunks: Vec<Bytes> = bytes.chunks(8192).map(Bytes::copy_from_slice).collect();
        // Every chunk, then a body that never ends, as from a client that stalls.
        let stalled = stream::iter(chunks.into_iter().enumerate().map(move |(i, c)| {
            if i + 1 == n {
                let _ = sent_tx.take().map(|tx| tx.send(()));
            }
            Ok::<_, String>(c)
        }))
        .chain(stream::pending());
        tokio::select! {
            r = store.stage(stalled, u64::MAX) => panic!("the upload cannot finish: {r:?}"),
            _ = sent_rx => {}
        }
        assert!(entries(&root.path().join("incoming")).is_empty());
    }

    /// A chunk that counts itself while alive.
    struct Counted {
        data: Arc<Vec<u8>>,
        alive: Arc<AtomicUsize>,
    }

    impl AsRef<[u8]> for Counted {
        fn as_ref(&self) -> &[u8] {
            &self.data
        }
    }

    impl Drop for Counted {
        fn drop(&mut self) {
            self.alive.fetch_sub(1, Ordering::SeqCst);
        }
    }

    #[tokio::test]
    async fn a_large_body_is_written_as_it_arrives() {
        const CHUNK: usize = 1 << 20;
        const CHUNKS: usize = 256;
        let (_root, store) = open_store();
        let data: Arc<Vec<u8>> = Arc::new((0..CHUNK).map(|i| (i * 7 + i / 4099) as u8).collect());
        let alive = Arc::new(AtomicUsize::new(0));
        let max_alive = Arc::new(AtomicUsize::new(0));
        let (d, a, m) = (data.clone(), alive.clone(), max_alive.clone());
        let chunks = stream::iter((0..CHUNKS).map(move |_| {
            let now = a.fetch_add(1, Ordering::SeqCst) + 1;
            m.fetch_max(now, Ordering::SeqCst);
            Ok::<_, String>(Bytes::from_owner(Counted {
                data: d.clone(),
                alive: a.clone(),
            }))
        }));
        let staged = store.stage(chunks, u64::MAX).await.unwrap();

        let mut hasher = Sha256::new();
        for _ in 0..CHUNKS {
            hasher.update(data.as_slice());
        }
        assert_eq!(staged.sha256(), hex(&hasher.finalize()));
        assert_eq!(staged.bytes(), (CHUNK * CHUNKS) as u64);
        assert_eq!(alive.load(Ordering::SeqCst), 0);
        // Queued, held by the writer, waiting to be sent, just produced: never the whole body.
        let most = max_alive.load(Ordering::SeqCst);
        assert!(
            most <= CHANNEL_CHUNKS + 3,
            "{most} chunks were in memory at once"
        );
    }
}
