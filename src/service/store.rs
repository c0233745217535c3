//! Content-addressed storage of uploaded snapshot files.
//!
//! An upload goes through three steps, and only the last makes it visible:
//!
//! 1. [`Store::stage`] streams the request body into a new file under `incoming/`, hashing it
//!    (SHA-256) on the way, and fsyncs it. The body is never held in memory whole: chunks pass
//!    through a bounded channel to a blocking writer thread, so at most [`CHANNEL_CHUNKS`] chunks
//!    (plus the one being received) are in memory at any time, and a slow disk slows the sender
//!    down instead of filling memory.
//! 2. [`validate_part`] (and, once every part of a multi-file snapshot is in, [`validate_parts`])
//!    reads the staged file as Gadget binary or HDF5 (told apart by content). It is blocking:
//!    call it inside `spawn_blocking`.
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
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};

use bytes::Bytes;
use futures_core::Stream;
use sha2::{Digest, Sha256};
use tokio::sync::mpsc;
use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{Endian, Format, Header, Layout, SnapshotError};

use crate::hdf5::{Hdf5Error, Hdf5Layout, Hdf5Snapshot};

/// Body chunks queued between the receiving task and the writer thread. With HTTP frames of
/// 16–64 KiB this is at most a few MiB in memory per upload (16 MiB for 1 MiB chunks), and it is
/// deep enough that the writer rarely waits for the network or the network for the writer.
pub const CHANNEL_CHUNKS: usize = 16;

/// The writer thread's buffer (bytes): small chunks are gathered into writes of this size;
/// larger ones go to the file directly.
const WRITE_BUF_BYTES: usize = 1 << 20;

/// Read buffer (bytes) when validating: the header scan reads only markers, labels and the
/// header, seeking over the particle data, and the value check reads windows larger than the
/// buffer, which bypass it; so a small buffer is enough.
const READ_BUF_BYTES: usize = 1 << 16;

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

/// What a validated snapshot file (or complete set of parts) holds, for the API's response.
/// Field names follow `ttt inspect`; values are in the file's own units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SnapshotSummary {
    /// Gadget binary format 1 (plain records) or 2 (labelled blocks), or `"hdf5"`.
    pub format: SummaryFormat,
    /// For HDF5, the code whose layout the file follows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<Hdf5Layout>,
    /// Byte order, `"little"` or `"big"`.
    pub endianness: Endian,
    /// Bytes per particle ID: 4 or 8.
    pub id_bytes: u8,
    /// Bytes per float of POS, VEL and MASS: 4 or 8.
    pub float_bytes: u8,
    /// Files the snapshot is split into (the header's `num_files`, at least 1).
    pub num_files: u32,
    /// Particles of each type in this file (for a set of parts: in all of them).
    pub npart: [u64; 6],
    /// Particles of each type in the whole snapshot, as the header claims.
    pub npart_total: [u64; 6],
    /// Redshift z from the header.
    pub redshift: f64,
    /// Scale factor a from the header.
    pub scale_factor: f64,
    /// Box side (file length units; kpc/h for Gadget's defaults).
    pub box_file_units: f64,
    /// Ω_m.
    pub omega_m: f64,
    /// Ω_Λ.
    pub omega_lambda: f64,
    /// Hubble parameter h.
    pub h: f64,
    /// Mass of each type (file mass units); 0 where the masses are in the MASS block.
    pub mass_table: [f64; 6],
    /// Size of the file (for a set of parts: of all of them), bytes.
    pub bytes: u64,
}

/// What an uploaded file (or complete set of parts) holds: particles or a halo catalogue.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum PartSummary {
    /// A GADGET-4 FoF/SUBFIND catalogue (its `kind` says so).
    Catalogue(CatalogueSummary),
    /// A snapshot.
    Snapshot(SnapshotSummary),
}

impl PartSummary {
    /// `"snapshot"` or `"catalogue"`, as the `kind` column stores it.
    pub fn kind(&self) -> &'static str {
        match self {
            PartSummary::Catalogue(_) => "catalogue",
            PartSummary::Snapshot(_) => "snapshot",
        }
    }

    /// Files the snapshot or catalogue is split into, as its header says.
    pub fn num_files(&self) -> u32 {
        match self {
            PartSummary::Catalogue(c) => c.num_files,
            PartSummary::Snapshot(s) => s.num_files,
        }
    }
}

/// What a validated GADGET-4 `fof_subhalo_tab` file (or set of parts) holds, in its own units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueSummary {
    /// Always `"catalogue"`.
    pub kind: CatalogueTag,
    /// Gadget binary format 1 or 2, or `"hdf5"`.
    pub format: SummaryFormat,
    /// Files the catalogue is split into.
    pub num_files: u32,
    /// FoF groups in this file (for a set of parts: in all of them).
    pub n_groups: u64,
    /// SUBFIND subhaloes, likewise.
    pub n_subhaloes: u64,
    /// Particle IDs in groups, likewise.
    pub n_ids: u64,
    /// Redshift z of the output.
    pub redshift: f64,
    /// Scale factor a of the output.
    pub scale_factor: f64,
    /// Box side (file length units).
    pub box_file_units: f64,
    /// Size of the file (for a set of parts: of all of them), bytes.
    pub bytes: u64,
}

/// The one value `"catalogue"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CatalogueTag {
    /// A halo catalogue.
    Catalogue,
}

impl CatalogueSummary {
    fn from_info(info: &crate::catalogues::CatalogueInfo) -> Result<Self, StoreError> {
        let format = match info.format.as_str() {
            "1" => SummaryFormat::Gadget(1),
            "2" => SummaryFormat::Gadget(2),
            "hdf5" => SummaryFormat::Hdf5(Hdf5Tag::Hdf5),
            other => {
                return Err(StoreError::Invalid(format!(
                    "unknown catalogue format {other:?}"
                )));
            }
        };
        Ok(Self {
            kind: CatalogueTag::Catalogue,
            format,
            num_files: info.num_files,
            n_groups: info.n_groups,
            n_subhaloes: info.n_subhaloes,
            n_ids: info.n_ids,
            redshift: info.redshift,
            scale_factor: info.scale_factor,
            box_file_units: info.box_file_units,
            bytes: info.bytes,
        })
    }
}

/// Validates one uploaded file, a snapshot or a halo catalogue (told apart by content):
/// [`validate_part`] or the catalogue reader's checks. Blocking.
///
/// # Errors
/// As [`validate_part`]; for a catalogue, [`StoreError::Invalid`] with the reader's message.
pub fn validate_upload(path: &Path) -> Result<PartSummary, StoreError> {
    if is_catalogue(path)? {
        let info = crate::catalogues::validate_catalogue_part(path)
            .map_err(|e| catalogue_error(e, &[path]))?;
        return Ok(PartSummary::Catalogue(CatalogueSummary::from_info(&info)?));
    }
    validate_part(path).map(PartSummary::Snapshot)
}

/// Validates the parts 0..n of a snapshot or catalogue of `kind` (`"snapshot"` or
/// `"catalogue"`) as one: [`validate_parts`], or the catalogue reader's combination. Blocking.
///
/// # Errors
/// As [`validate_parts`]; a part of the other kind is refused.
pub fn validate_upload_parts(paths: &[PathBuf], kind: &str) -> Result<PartSummary, StoreError> {
    if kind == "catalogue" {
        for (i, p) in paths.iter().enumerate() {
            if !is_catalogue(p)? {
                return Err(StoreError::Invalid(format!(
                    "part {i} is not a halo catalogue"
                )));
            }
        }
        let (_, info) = crate::catalogues::load_catalogue_files(paths).map_err(|e| {
            let names: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
            catalogue_error(e, &names)
        })?;
        return Ok(PartSummary::Catalogue(CatalogueSummary::from_info(&info)?));
    }
    validate_parts(paths).map(PartSummary::Snapshot)
}

fn is_catalogue(path: &Path) -> Result<bool, StoreError> {
    crate::catalogues::is_catalogue(path)
        .map_err(|e| StoreError::Io(std::io::Error::other(format!("{e:#}"))))
}

/// The catalogue reader's error: its whole chain, with the stored files' paths (content
/// addresses the client never sees) replaced by `part k`.
fn catalogue_error(e: anyhow::Error, paths: &[&Path]) -> StoreError {
    let mut text = format!("{e:#}");
    for (k, p) in paths.iter().enumerate() {
        text = text.replace(&p.display().to_string(), &format!("part {k}"));
    }
    match e.downcast_ref::<std::io::Error>() {
        Some(io) if io.kind() != std::io::ErrorKind::InvalidData => {
            StoreError::Io(std::io::Error::new(io.kind(), text))
        }
        _ => StoreError::Invalid(text),
    }
}

/// A snapshot file's format as the API reports it: `1`, `2` or `"hdf5"` (as `ttt inspect`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum SummaryFormat {
    /// Gadget binary format 1 or 2.
    Gadget(u8),
    /// HDF5.
    Hdf5(Hdf5Tag),
}

/// The one value `"hdf5"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hdf5Tag {
    /// HDF5.
    Hdf5,
}

/// How one part is laid out; the parts of a snapshot must agree.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PartLayout {
    Gadget(Layout),
    Hdf5 {
        layout: Hdf5Layout,
        float_bytes: u8,
        id_bytes: u8,
        endian: Endian,
    },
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

/// Reads a staged or stored file completely as Gadget binary or HDF5 — blocking; call it inside
/// `spawn_blocking`.
///
/// For Gadget binary this is what [`gadget::read_file`] checks, by the same code
/// ([`gadget::check_file`]) but keeping no particle (memory stays at one window of values): the
/// format and byte order from the first marker, the header and its values, every block's
/// leading and trailing record markers (in format 2 every block label too) checked against each
/// other, against the header's counts and against the file's length, then every position,
/// velocity and per-particle mass (finite, within the box, > 0). Once that passes, `read_file`
/// cannot fail except on a disk error, so a job never meets a file its upload let through.
///
/// An HDF5 file's compressed chunks can be corrupt in ways its metadata does not show, so it is
/// read whole, in row windows (memory stays at one window): the superblock's length against the
/// file's, every dataset's shape against the header's counts, and every value as the binary
/// reader checks it.
///
/// # Errors
/// [`StoreError::Invalid`] for a file the readers would refuse (the message is theirs: block,
/// byte offset or dataset, and what is wrong), [`StoreError::Io`] when it cannot be read.
pub fn validate_part(path: &Path) -> Result<SnapshotSummary, StoreError> {
    let (header, layout, bytes) = scan_part(path, true)?;
    Ok(summarise(
        &header,
        layout,
        header.npart.map(u64::from),
        bytes,
    ))
}

/// Checks that parts 0..n (paths in order) form one multi-file snapshot — each valid as in
/// [`validate_part`], all with `num_files = n` and one layout, agreeing on time, redshift, box,
/// cosmology, mass table and totals, no file given twice, and the per-file counts adding up to
/// the totals (the checks [`gadget::combine`] makes, here on headers only) — and returns the
/// combined summary. A single path whose header says it is the only file is a single-file
/// snapshot, as `ttt inspect` reads it. Blocking.
///
/// # Errors
/// [`StoreError::Invalid`] naming the first part and field that disagree, [`StoreError::Io`]
/// when a part cannot be read.
pub fn validate_parts(paths: &[PathBuf]) -> Result<SnapshotSummary, StoreError> {
    let n = paths.len();
    if n == 0 {
        return Err(StoreError::Invalid("no parts given".to_string()));
    }
    let parts = paths
        .iter()
        .enumerate()
        // Each part was read whole when it was uploaded; the headers are what is new here.
        .map(|(i, p)| scan_part(p, false).map_err(|e| in_part(i, e)))
        .collect::<Result<Vec<_>, _>>()?;
    let bad = |detail: String| Err(StoreError::Invalid(detail));
    let (h0, layout0, _) = &parts[0];
    if n == 1 && h0.num_files <= 1 {
        return validate_part(&paths[0]);
    }
    // One layout and no file twice first: a part given twice can also make the counts
    // disagree, and "the same file" is the message that says what happened.
    for (i, (_, layout, _)) in parts.iter().enumerate() {
        if let Some(j) = (0..i).find(|&j| paths[j] == paths[i]) {
            return bad(format!("parts {j} and {i} are the same file"));
        }
        if layout != layout0 {
            return bad(format!(
                "part {i} is laid out as {layout:?}, part 0 as {layout0:?}"
            ));
        }
    }
    let headers: Vec<&Header> = parts.iter().map(|(h, _, _)| h).collect();
    let npart =
        gadget::check_part_headers(&headers).map_err(|e| StoreError::Invalid(e.to_string()))?;
    let bytes = parts.iter().map(|(_, _, b)| b).sum();
    Ok(summarise(h0, *layout0, npart, bytes))
}

/// Header, layout and size (bytes) of one file, every record checked; its particle values too
/// when `read_data`.
fn scan_part(path: &Path, read_data: bool) -> Result<(Header, PartLayout, u64), StoreError> {
    let file = File::open(path)?;
    let bytes = file.metadata()?.len();
    if crate::hdf5::is_hdf5(path)? {
        let hdf5_error = |e: Hdf5Error| match e {
            Hdf5Error::Io { source, .. } => StoreError::Io(source),
            Hdf5Error::Invalid { detail, .. } => StoreError::Invalid(format!("HDF5: {detail}")),
        };
        let snap = Hdf5Snapshot::open(path, 1).map_err(hdf5_error)?;
        if read_data {
            snap.check_all().map_err(hdf5_error)?;
        }
        let info = snap.info();
        let layout = PartLayout::Hdf5 {
            layout: info.layout,
            float_bytes: info.float_bytes,
            id_bytes: info.id_bytes,
            endian: info.endian,
        };
        return Ok((info.header.clone(), layout, bytes));
    }
    let mut r = BufReader::with_capacity(READ_BUF_BYTES, file);
    let read = if read_data {
        gadget::check_file(&mut r)
    } else {
        gadget::read_header(&mut r)
    };
    let (header, layout) = read.map_err(|e| match e {
        SnapshotError::Io { offset, source } => StoreError::Io(std::io::Error::new(
            source.kind(),
            format!("reading byte {offset} of {}: {source}", path.display()),
        )),
        other => StoreError::Invalid(other.to_string()),
    })?;
    Ok((header, PartLayout::Gadget(layout), bytes))
}

/// Prefixes an error with the part it concerns.
fn in_part(i: usize, e: StoreError) -> StoreError {
    match e {
        StoreError::Invalid(m) => StoreError::Invalid(format!("part {i}: {m}")),
        StoreError::Io(e) => {
            StoreError::Io(std::io::Error::new(e.kind(), format!("part {i}: {e}")))
        }
        other => other,
    }
}

fn summarise(h: &Header, layout: PartLayout, npart: [u64; 6], bytes: u64) -> SnapshotSummary {
    let (format, hdf5_layout, endianness, id_bytes, float_bytes) = match layout {
        PartLayout::Gadget(l) => (
            SummaryFormat::Gadget(match l.format {
                Format::One => 1,
                Format::Two => 2,
            }),
            None,
            l.endian,
            l.id_bytes,
            l.float_bytes,
        ),
        PartLayout::Hdf5 {
            layout,
            float_bytes,
            id_bytes,
            endian,
        } => (
            SummaryFormat::Hdf5(Hdf5Tag::Hdf5),
            Some(layout),
            endian,
            id_bytes,
            float_bytes,
        ),
    };
    SnapshotSummary {
        format,
        layout: hdf5_layout,
        endianness,
        id_bytes,
        float_bytes,
        num_files: h.num_files.max(1) as u32,
        npart,
        npart_total: h.npart_total,
        redshift: h.redshift,
        scale_factor: h.time,
        box_file_units: h.box_size,
        omega_m: h.omega0,
        omega_lambda: h.omega_lambda,
        h: h.hubble_param,
        mass_table: h.mass,
        bytes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::stream::{self, StreamExt};
    use std::sync::Arc;
    use std::sync::atomic::AtomicUsize;
    use ttt_core::snapshot::GadgetFile;

    const FIXTURE: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/gadget4-tcdm-32/"
    );

    fn fixture(name: &str) -> Vec<u8> {
        fs::read(format!("{FIXTURE}{name}")).expect("fixture")
    }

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

    fn write_parts(dir: &Path, name: &str, file: &GadgetFile, k: usize) -> Vec<PathBuf> {
        let layout = Layout {
            format: Format::Two,
            endian: Endian::Big,
            float_bytes: 4,
            id_bytes: 4,
        };
        write_files(dir, name, &gadget::split(file, k), layout)
    }

    /// Each of `parts` as `dir/{name}.{i}` in `layout`.
    fn write_files(dir: &Path, name: &str, parts: &[GadgetFile], layout: Layout) -> Vec<PathBuf> {
        parts
            .iter()
            .enumerate()
            .map(|(i, part)| {
                let p = dir.join(format!("{name}.{i}"));
                let mut out = BufWriter::new(File::create(&p).unwrap());
                gadget::write_file(&mut out, part, layout).unwrap();
                out.flush().unwrap();
                p
            })
            .collect()
    }

    fn read_fixture(name: &str) -> GadgetFile {
        let mut r = BufReader::new(File::open(format!("{FIXTURE}{name}")).unwrap());
        gadget::read_file(&mut r).unwrap().0
    }

    #[test]
    fn multi_file_parts_validate_together_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let z0 = read_fixture("format2/snapshot_005");
        let z50 = read_fixture("format1/snapshot_000");
        let parts = write_parts(dir.path(), "snap_005", &z0, 3);

        for p in &parts {
            let s = validate_part(p).unwrap();
            assert_eq!((s.num_files, s.npart_total[1]), (3, 32768));
            assert!(s.npart[1] < 32768);
        }
        let s = validate_parts(&parts).unwrap();
        assert_eq!(s.num_files, 3);
        assert_eq!(s.npart, [0, 32768, 0, 0, 0, 0]);
        assert_eq!(
            (s.format, s.endianness),
            (SummaryFormat::Gadget(2), Endian::Big)
        );
        assert_eq!(s.redshift, 0.0);
        let total: u64 = parts.iter().map(|p| fs::metadata(p).unwrap().len()).sum();
        assert_eq!(s.bytes, total);

        let missing = invalid_message(validate_parts(&parts[..2]));
        assert!(missing.contains("num_files = 3"), "{missing}");
        let mut extra = parts.clone();
        extra.push(dir.path().join("snap_005.3"));
        fs::copy(&parts[2], &extra[3]).unwrap();
        let msg = invalid_message(validate_parts(&extra));
        assert!(msg.contains("4 parts"), "{msg}");
        let twice = vec![parts[0].clone(), parts[0].clone(), parts[2].clone()];
        let msg = invalid_message(validate_parts(&twice));
        assert!(msg.contains("same file"), "{msg}");

        let other = write_parts(dir.path(), "snap_000", &z50, 3);
        let mixed = vec![parts[0].clone(), other[1].clone(), parts[2].clone()];
        let msg = invalid_message(validate_parts(&mixed));
        assert!(msg.contains("part 1") && msg.contains("time"), "{msg}");

        // A part of the same snapshot split another way.
        let five = write_parts(dir.path(), "snap_005_in5", &z0, 5);
        let mut bad_counts = parts.clone();
        bad_counts[1] = five[1].clone();
        let msg = invalid_message(validate_parts(&bad_counts));
        assert!(msg.contains("num_files"), "{msg}");

        // One part of a multi-file snapshot is not a snapshot on its own.
        let msg = invalid_message(validate_parts(&parts[..1]));
        assert!(msg.contains("num_files = 3"), "{msg}");
        assert!(matches!(validate_parts(&[]), Err(StoreError::Invalid(_))));
        // A single file passes as itself.
        let single = PathBuf::from(format!("{FIXTURE}format1/snapshot_000"));
        assert_eq!(
            validate_parts(std::slice::from_ref(&single))
                .unwrap()
                .num_files,
            1
        );
    }

    #[test]
    fn parts_whose_counts_do_not_add_up_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let z0 = read_fixture("format2/snapshot_005");
        let mut parts = gadget::split(&z0, 2);
        // Part 1 loses its last 10 particles, but its header keeps the totals.
        let p1 = &mut parts[1];
        let n = p1.ids.len() - 10;
        p1.header.npart[1] -= 10;
        p1.pos.truncate(n);
        p1.vel.truncate(n);
        p1.ids.truncate(n);
        let layout = Layout {
            format: Format::One,
            endian: Endian::Little,
            float_bytes: 4,
            id_bytes: 4,
        };
        let paths = write_files(dir.path(), "s", &parts, layout);
        let msg = invalid_message(validate_parts(&paths));
        assert!(
            msg.contains("32758") && msg.contains("npart_total"),
            "{msg}"
        );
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

    /// The fixture's z = 50 particles as a `k`-file GADGET-4-style HDF5 snapshot.
    fn write_hdf5_parts(dir: &Path, k: usize) -> Vec<PathBuf> {
        use hdf5_pure::{AttrValue, FileBuilder};
        let f = read_fixture("format1/snapshot_000");
        let h = &f.header;
        let n = f.ids.len();
        (0..k)
            .map(|part| {
                let (lo, hi) = (n * part / k, n * (part + 1) / k);
                let m = (hi - lo) as u64;
                let floats = |v: &[[f64; 3]]| -> Vec<f32> {
                    v[lo..hi].iter().flatten().map(|&x| x as f32).collect()
                };
                let ids: Vec<u32> = f.ids[lo..hi].iter().map(|&i| i as u32).collect();
                let mut b = FileBuilder::new();
                let mut hg = b.create_group("Header");
                hg.set_attr("BoxSize", AttrValue::F64(h.box_size));
                hg.set_attr("MassTable", AttrValue::F64Array(h.mass.to_vec()));
                hg.set_attr("NumFilesPerSnapshot", AttrValue::I32(k as i32));
                hg.set_attr(
                    "NumPart_ThisFile",
                    AttrValue::U32Array(vec![0, m as u32, 0, 0, 0, 0]),
                );
                hg.set_attr(
                    "NumPart_Total",
                    AttrValue::U64Array(vec![0, n as u64, 0, 0, 0, 0]),
                );
                hg.set_attr("Redshift", AttrValue::F64(h.redshift));
                hg.set_attr("Time", AttrValue::F64(h.time));
                b.add_group(hg.finish());
                let mut pg = b.create_group("Parameters");
                pg.set_attr("Omega0", AttrValue::F64(h.omega0));
                pg.set_attr("OmegaLambda", AttrValue::F64(h.omega_lambda));
                pg.set_attr("HubbleParam", AttrValue::F64(h.hubble_param));
                b.add_group(pg.finish());
                let mut pt = b.create_group("PartType1");
                pt.create_dataset("Coordinates")
                    .with_f32_data(&floats(&f.pos))
                    .with_shape(&[m, 3]);
                pt.create_dataset("Velocities")
                    .with_f32_data(&floats(&f.vel))
                    .with_shape(&[m, 3]);
                pt.create_dataset("ParticleIDs")
                    .with_u32_data(&ids)
                    .with_shape(&[m]);
                b.add_group(pt.finish());
                let path = dir.join(format!("snap.{part}.hdf5"));
                b.write(&path).unwrap();
                path
            })
            .collect()
    }

    #[test]
    fn hdf5_parts_validate_together_and_a_truncated_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let parts = write_hdf5_parts(dir.path(), 2);
        for p in &parts {
            let s = validate_part(p).unwrap();
            assert_eq!(s.format, SummaryFormat::Hdf5(Hdf5Tag::Hdf5));
            assert_eq!(s.layout, Some(Hdf5Layout::Gadget4));
            assert_eq!((s.num_files, s.npart[1]), (2, 16384));
        }
        let s = validate_parts(&parts).unwrap();
        assert_eq!(
            (s.npart[1], s.npart_total[1], s.redshift),
            (32768, 32768, 50.0)
        );
        let msg = invalid_message(validate_parts(&parts[..1]));
        assert!(msg.contains("num_files"), "{msg}");
        let binary = PathBuf::from(format!("{FIXTURE}format1/snapshot_000"));
        let msg = invalid_message(validate_parts(&[parts[0].clone(), binary]));
        assert!(msg.contains("part 1"), "{msg}");

        let bytes = fixture("hdf5/snapshot_005.hdf5");
        let cut = dir.path().join("cut.hdf5");
        std::fs::write(&cut, &bytes[..bytes.len() - 1000]).unwrap();
        let msg = invalid_message(validate_part(&cut));
        assert!(msg.contains("HDF5") && msg.contains("truncated"), "{msg}");
    }
}
