//! Snapshots registered where they lie: `POST /v1/simulations/{id}/snapshots/{label}` with
//! `{"path": "run7/snapdir_005/snap_005"}` records files under an import root
//! (`ttt serve --import-root DIR`) without copying them.
//!
//! The path is relative to a root (the first root that has it); `..`, absolute paths and
//! anything that resolves (symbolic links included) outside its root are refused. It names a
//! single file, one part of a multi-file set (`snap_005.3`, `snap_005.3.hdf5`) or the set's
//! base (`snap_005`, whose parts are `snap_005.0` …), a snapshot or a halo catalogue. The
//! request records each part's resolved path, size and modification time and answers 202; a
//! background check then reads the files exactly as an upload's are read ([`validate_upload`],
//! [`validate_upload_parts`]), hashes them, and marks the snapshot complete, with its state
//! and progress on the snapshot's `registration`. A job that names the snapshot meanwhile
//! waits for it.
//!
//! A job reads the file at its recorded path, and only if it is still under a root of the
//! running server and has its recorded size and modification time (or, touched, still its
//! SHA-256): [`check_unchanged`], run where the job runs. Deleting a simulation deletes the
//! records, never the files.

use std::io::Read;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::{Path as UrlPath, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::AppState;
use super::auth::Caller;
use super::db::{Db, InPlaceFile, NewInPlacePart, Registered};
use super::error::{ApiError, AppJson, JsonBody};
use super::simulations::check_label;
use super::snapshots::Snapshot;
use super::store::{validate_upload, validate_upload_parts};
use super::uploads::MAX_PARTS;
use crate::snapfiles::snapshot_parts;

/// The longest path a registration may give.
const MAX_PATH_BYTES: usize = 4096;
/// Background checks that read files at once, server-wide (each reads its files whole).
const CONCURRENT_CHECKS: usize = 2;
/// How often a check's progress is written.
const PROGRESS_INTERVAL: Duration = Duration::from_millis(500);
/// Read buffer when hashing.
const HASH_BUF_BYTES: usize = 1 << 20;

/// The import roots of a running server, resolved, and the permits of its background checks.
#[derive(Debug)]
pub struct ImportRoots {
    roots: Vec<PathBuf>,
    checks: Arc<tokio::sync::Semaphore>,
}

/// One file found for a registration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundPart {
    /// The resolved path, inside its root.
    pub path: PathBuf,
    /// The path relative to its root, as users see it.
    pub shown: String,
}

impl ImportRoots {
    /// The roots `dirs`, each resolved (symbolic links followed) and required to be a
    /// directory.
    ///
    /// # Errors
    /// A root that does not exist or is not a directory.
    pub fn new(dirs: &[PathBuf]) -> anyhow::Result<Self> {
        let mut roots = Vec::with_capacity(dirs.len());
        for dir in dirs {
            let resolved = std::fs::canonicalize(dir)
                .map_err(|e| anyhow::anyhow!("import root {}: {e}", dir.display()))?;
            if !resolved.is_dir() {
                anyhow::bail!("import root {} is not a directory", dir.display());
            }
            roots.push(resolved);
        }
        Ok(Self {
            roots,
            checks: Arc::new(tokio::sync::Semaphore::new(CONCURRENT_CHECKS)),
        })
    }

    /// The resolved roots.
    pub fn roots(&self) -> &[PathBuf] {
        &self.roots
    }

    /// The root `path` (resolved now) lies in, if any.
    pub fn root_of(&self, path: &Path) -> Option<&Path> {
        let resolved = std::fs::canonicalize(path).ok()?;
        self.roots
            .iter()
            .find(|r| resolved.starts_with(r))
            .map(PathBuf::as_path)
    }

    /// `path` as users see it: relative to its root, else its file name.
    pub fn shown(&self, path: &Path) -> String {
        self.roots
            .iter()
            .find_map(|r| path.strip_prefix(r).ok())
            .or_else(|| path.file_name().map(Path::new))
            .map(|p| p.display().to_string())
            .unwrap_or_default()
    }

    /// The files `relative` names under the first root that has it, in part order.
    ///
    /// # Errors
    /// In words for the user (no absolute path of the server's in them): a path that is
    /// absolute, climbs with `..`, or is not there; a directory; a file that resolves outside
    /// its root.
    pub fn resolve(&self, relative: &str) -> Result<Vec<FoundPart>, String> {
        if self.roots.is_empty() {
            return Err("this server has no import roots (ttt serve --import-root DIR)".into());
        }
        check_relative(relative)?;
        for root in &self.roots {
            let Some(parts) = find_parts(&root.join(relative))? else {
                continue;
            };
            return parts
                .into_iter()
                .map(|p| confine(root, &p, relative))
                .collect();
        }
        Err(format!("no file {relative:?} under the import roots"))
    }
}

/// A path a user may give: relative, of plain names only.
fn check_relative(relative: &str) -> Result<(), String> {
    if relative.is_empty() {
        return Err("is empty".into());
    }
    if relative.len() > MAX_PATH_BYTES {
        return Err(format!("is longer than {MAX_PATH_BYTES} bytes"));
    }
    if relative.contains('\0') {
        return Err("holds a NUL byte".into());
    }
    let path = Path::new(relative);
    if path.is_absolute() || relative.starts_with('/') {
        return Err(format!(
            "{relative:?} is absolute; give it relative to an import root"
        ));
    }
    for c in path.components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => {
                return Err(format!("{relative:?} climbs out with '..'"));
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(format!("{relative:?} is not a relative path"));
            }
        }
    }
    Ok(())
}

/// The files a candidate path names, as the readers find them ([`snapshot_parts`]): itself,
/// its multi-file set, or `name.hdf5`; `None` when there is nothing by that name.
fn find_parts(candidate: &Path) -> Result<Option<Vec<PathBuf>>, String> {
    let name = candidate
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if candidate.is_dir() {
        return Err(format!(
            "{name:?} is a directory: give a snapshot file, one of its parts or a multi-file \
             set's base name"
        ));
    }
    // A finder's set whose headers do not say how many files it has (Rockstar's chunks, AHF's
    // pair) is found by its names; a chunk missing inside is named.
    if candidate.is_file() || !candidate.exists() {
        match crate::catalogues::finder_files(candidate) {
            Ok(Some(files)) => return Ok(Some(files)),
            Ok(None) => {}
            Err(e) => return Err(format!("{name:?}: {e:#}")),
        }
    }
    let parts = snapshot_parts(candidate);
    if parts.len() > MAX_PARTS as usize {
        return Err(format!("{name:?} has more than {MAX_PARTS} parts"));
    }
    if !parts.is_empty() {
        return Ok(Some(parts));
    }
    let hdf5 = candidate.with_file_name(format!("{name}.hdf5"));
    Ok(hdf5.is_file().then(|| vec![hdf5]))
}

/// `path` resolved, required to stay in `root` and to be a regular file.
fn confine(root: &Path, path: &Path, relative: &str) -> Result<FoundPart, String> {
    let shown = path
        .strip_prefix(root)
        .map(|p| p.display().to_string())
        .unwrap_or_else(|_| relative.to_string());
    let resolved =
        std::fs::canonicalize(path).map_err(|e| format!("{shown:?} cannot be resolved: {e}"))?;
    if !resolved.starts_with(root) {
        return Err(format!(
            "{shown:?} leads outside its import root (through a symbolic link)"
        ));
    }
    if !resolved.is_file() {
        return Err(format!("{shown:?} is not a regular file"));
    }
    Ok(FoundPart {
        path: resolved,
        shown,
    })
}

/// A file's size and modification time (ns since the epoch).
pub fn stat(path: &Path) -> std::io::Result<(u64, i64)> {
    let meta = std::fs::metadata(path)?;
    let mtime = meta
        .modified()?
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
    Ok((meta.len(), mtime))
}

/// The SHA-256 of a file, lowercase hex, calling `progress` with the bytes read so far.
///
/// # Errors
/// Read errors.
pub fn hash_file(path: &Path, mut progress: impl FnMut(u64)) -> std::io::Result<String> {
    let mut file = std::fs::File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; HASH_BUF_BYTES];
    let mut done = 0u64;
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        done += n as u64;
        progress(done);
    }
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// What a job expects of an in-place file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expected {
    /// Size (bytes) when registered.
    pub bytes: u64,
    /// Modification time when registered, ns since the epoch.
    pub mtime_ns: i64,
    /// SHA-256 when registered.
    pub sha256: String,
    /// The file as its owner knows it: its path relative to its import root.
    pub shown: String,
}

/// Checks that an in-place file is as it was registered: the same size, and the same
/// modification time or else (touched, perhaps copied back) the same SHA-256.
///
/// # Errors
/// Words for the user naming the file (`shown`) and what changed.
pub fn check_unchanged(path: &Path, expected: &Expected) -> Result<(), String> {
    let shown = &expected.shown;
    let again = "register it again to analyse it as it is now";
    let (bytes, mtime_ns) =
        stat(path).map_err(|e| format!("the in-place file {shown} cannot be read: {e}"))?;
    if bytes != expected.bytes {
        return Err(format!(
            "the in-place file {shown} changed since it was registered ({} bytes then, {bytes} \
             bytes now): {again}",
            expected.bytes
        ));
    }
    if mtime_ns == expected.mtime_ns {
        return Ok(());
    }
    let sha256 = hash_file(path, |_| {})
        .map_err(|e| format!("the in-place file {shown} cannot be read: {e}"))?;
    if sha256 != expected.sha256 {
        return Err(format!(
            "the in-place file {shown} changed since it was registered (its modification time \
             and its SHA-256 differ): {again}"
        ));
    }
    Ok(())
}

/// The body of a registration.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewRegistration {
    /// The file (or multi-file base) relative to an import root.
    pub path: String,
}

impl JsonBody for NewRegistration {}

/// `POST /v1/simulations/{id}/snapshots/{label}` with `{"path": …}` → 202 with the snapshot,
/// its `registration` being checked; 403 on a server without import roots, 404 without the
/// simulation, 409 for a label that holds files, 422 for a path that is not one of a root's
/// files, 429 with too many registrations being checked.
pub async fn register(
    caller: Caller,
    State(state): State<AppState>,
    UrlPath((id, label)): UrlPath<(i64, String)>,
    AppJson(body): AppJson<NewRegistration>,
) -> Result<Response, ApiError> {
    check_label(&label).map_err(|m| ApiError::invalid("label", m))?;
    let roots = state.import_roots.clone();
    if roots.roots().is_empty() {
        return Err(ApiError::Forbidden(
            "this server registers no files in place: it was started without --import-root".into(),
        ));
    }
    let simulation = state
        .db
        .get_simulation(caller.scope(), id)
        .await?
        .map(|row| row.id)
        .ok_or_else(|| ApiError::NotFound(format!("no simulation {id}")))?;
    let pending = state.db.pending_registrations_of(caller.id).await?;
    let limit = state.config.max_uploads_per_token;
    if pending >= limit as i64 {
        return Err(ApiError::TooManyRequests {
            detail: format!(
                "{pending} registrations of this token are being checked (the limit is {limit})"
            ),
            retry_after_secs: 10,
        });
    }
    let relative = body.path.clone();
    let found = tokio::task::spawn_blocking(move || -> Result<_, String> {
        let found = roots.resolve(&relative)?;
        let kind = crate::filekind::sniff(&found[0].path)
            .map_err(|e| format!("{}: {e:#}", found[0].shown))?;
        let mut parts = Vec::with_capacity(found.len());
        for f in &found {
            let (bytes, mtime_ns) = stat(&f.path).map_err(|e| format!("{}: {e}", f.shown))?;
            parts.push(NewInPlacePart {
                bytes,
                file: InPlaceFile {
                    path: f.path.display().to_string(),
                    mtime_ns,
                },
            });
        }
        let kind = if kind.is_catalogue() {
            "catalogue"
        } else {
            "snapshot"
        };
        Ok((kind, parts))
    })
    .await
    .map_err(|e| anyhow::anyhow!("resolving a registration failed: {e}"))?;
    let (kind, parts) = found.map_err(|m| ApiError::invalid("path", m))?;
    let row = match state
        .db
        .register_in_place(simulation, &label, kind, &parts)
        .await?
    {
        Registered::Inserted(row) => row,
        Registered::LabelTaken => {
            return Err(ApiError::Conflict(format!(
                "simulation {id} has files under {label:?} already"
            )));
        }
        Registered::NoSimulation => return Err(ApiError::NotFound(format!("no simulation {id}"))),
    };
    spawn_check(
        state.db.clone(),
        state.import_roots.clone(),
        simulation,
        label,
    );
    let snapshot = Snapshot::from_row(row, &state.import_roots)?;
    Ok((StatusCode::ACCEPTED, axum::Json(snapshot)).into_response())
}

/// `GET /v1/import-roots` (admin) → the server's import roots.
pub async fn roots(
    caller: Caller,
    State(state): State<AppState>,
) -> Result<axum::Json<serde_json::Value>, ApiError> {
    if !caller.admin {
        return Err(ApiError::Forbidden(
            "only an admin token sees the import roots; paths to register are relative to them"
                .into(),
        ));
    }
    let roots: Vec<String> = state
        .import_roots
        .roots()
        .iter()
        .map(|r| r.display().to_string())
        .collect();
    Ok(axum::Json(serde_json::json!({ "roots": roots })))
}

/// Starts the background check of registration `label` of `simulation`.
pub fn spawn_check(db: Db, roots: Arc<ImportRoots>, simulation: i64, label: String) {
    tokio::spawn(async move {
        let Ok(_permit) = roots.checks.clone().acquire_owned().await else {
            return;
        };
        if let Err(e) = check_registration(&db, simulation, &label).await {
            tracing::error!(simulation, label, error = %e, "checking a registration failed");
        }
    });
}

/// Restarts the checks a stopped server left unfinished.
///
/// # Errors
/// Database errors.
pub async fn resume_checks(db: &Db, roots: &Arc<ImportRoots>) -> anyhow::Result<usize> {
    let pending = db.pending_registrations().await?;
    let n = pending.len();
    for (simulation, label) in pending {
        spawn_check(db.clone(), roots.clone(), simulation, label);
    }
    Ok(n)
}

/// Validates and hashes the files of a registration, then records how it ended.
async fn check_registration(db: &Db, simulation: i64, label: &str) -> anyhow::Result<()> {
    let Some(row) = db.get_snapshot(simulation, label).await? else {
        return Ok(());
    };
    if !row.registration.as_ref().is_some_and(|r| r.pending()) {
        return Ok(());
    }
    let files: Vec<(PathBuf, u64, i64)> = row
        .files
        .iter()
        .filter_map(|f| {
            let p = f.in_place.as_ref()?;
            Some((PathBuf::from(&p.path), f.bytes, p.mtime_ns))
        })
        .collect();
    let kind = row.kind.clone();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<(&'static str, f64)>();
    let work = tokio::task::spawn_blocking(move || check_files(&files, &kind, &tx));
    let mut last = Instant::now() - PROGRESS_INTERVAL;
    while let Some((state, fraction)) = rx.recv().await {
        if last.elapsed() >= PROGRESS_INTERVAL {
            db.registration_progress(simulation, label, state, fraction)
                .await?;
            last = Instant::now();
        }
    }
    match work.await? {
        Ok((header, hashes)) => {
            db.registration_ready(simulation, label, &header, &hashes)
                .await?;
            tracing::info!(simulation, label, "registered in place");
        }
        Err(error) => {
            db.registration_failed(simulation, label, &error).await?;
            tracing::warn!(simulation, label, error, "a registration was refused");
        }
    }
    Ok(())
}

/// The blocking side of a check: every part validated as an upload's, the set as one, every
/// part hashed, and none changed meanwhile. The whole set's header (JSON) and the hashes.
fn check_files(
    files: &[(PathBuf, u64, i64)],
    kind: &str,
    progress: &tokio::sync::mpsc::UnboundedSender<(&'static str, f64)>,
) -> Result<(String, Vec<String>), String> {
    let n = files.len();
    let name = |k: usize| {
        files[k]
            .0
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    for (k, (path, _, _)) in files.iter().enumerate() {
        // A file of VELOCIraptor's ASCII variant cannot be checked by itself (its .properties
        // are read with the set's .siminfo and .units): the set's check below reads them all.
        if kind == "catalogue"
            && crate::filekind::sniff(path).is_ok_and(|f| f.is_velociraptor_ascii())
        {
            let _ = progress.send(("checking", (k + 1) as f64 / n as f64));
            continue;
        }
        let summary = validate_upload(path).map_err(|e| format!("{}: {e}", name(k)))?;
        if summary.kind() != kind {
            return Err(format!(
                "{} is a {}, and {} a {kind}: a set of parts holds one or the other",
                name(k),
                summary.kind(),
                name(0)
            ));
        }
        if let Some(stated) = summary.stated_num_files()
            && stated as usize != n
        {
            return Err(format!(
                "{}'s header says the {kind} has num_files = {stated}, but {n} file(s) were \
                 found ({} …)",
                name(k),
                name(0)
            ));
        }
        let _ = progress.send(("checking", (k + 1) as f64 / n as f64));
    }
    let paths: Vec<PathBuf> = files.iter().map(|f| f.0.clone()).collect();
    let whole = validate_upload_parts(&paths, kind).map_err(|e| e.to_string())?;
    let header = serde_json::to_string(&whole).map_err(|e| e.to_string())?;
    let total: u64 = files.iter().map(|f| f.1).sum::<u64>().max(1);
    let mut before = 0u64;
    let mut hashes = Vec::with_capacity(n);
    for (k, (path, bytes, mtime_ns)) in files.iter().enumerate() {
        let sha = hash_file(path, |done| {
            let _ = progress.send(("hashing", (before + done) as f64 / total as f64));
        })
        .map_err(|e| format!("{}: {e}", name(k)))?;
        let now = stat(path).map_err(|e| format!("{}: {e}", name(k)))?;
        if now != (*bytes, *mtime_ns) {
            return Err(format!(
                "{} changed while it was being checked: register it again once it is written",
                name(k)
            ));
        }
        before += bytes;
        hashes.push(sha);
    }
    Ok((header, hashes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(path: &Path) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, b"x").unwrap();
    }

    #[test]
    fn a_path_resolves_to_its_file_or_its_set_and_never_outside_its_root() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("root");
        let outside = dir.path().join("outside");
        touch(&root.join("run7/single"));
        touch(&root.join("run7/h5.hdf5"));
        for k in 0..3 {
            touch(&root.join(format!("run7/multi.{k}")));
            touch(&root.join(format!("run7/cat.{k}.hdf5")));
        }
        touch(&outside.join("secret"));
        std::os::unix::fs::symlink(outside.join("secret"), root.join("run7/link")).unwrap();
        std::os::unix::fs::symlink(&outside, root.join("out")).unwrap();
        std::os::unix::fs::symlink(root.join("run7/single"), root.join("inner")).unwrap();
        let roots = ImportRoots::new(std::slice::from_ref(&root)).unwrap();
        let shown = |rel: &str| -> Vec<String> {
            roots
                .resolve(rel)
                .unwrap()
                .into_iter()
                .map(|f| f.shown)
                .collect()
        };
        assert_eq!(shown("run7/single"), ["run7/single"]);
        assert_eq!(shown("./run7/single"), ["run7/single"]);
        assert_eq!(shown("run7/h5"), ["run7/h5.hdf5"]);
        assert_eq!(shown("run7/h5.hdf5"), ["run7/h5.hdf5"]);
        let multi = ["run7/multi.0", "run7/multi.1", "run7/multi.2"];
        assert_eq!(shown("run7/multi"), multi);
        assert_eq!(shown("run7/multi.2"), multi);
        assert_eq!(shown("run7/cat").len(), 3);
        assert_eq!(shown("run7/cat.1.hdf5").len(), 3);
        // A link that stays inside is followed.
        assert_eq!(shown("inner"), ["inner"]);
        let resolved = roots.resolve("inner").unwrap();
        assert!(resolved[0].path.ends_with("run7/single"));

        for (rel, words) in [
            ("../outside/secret", "'..'"),
            ("run7/../../outside/secret", "'..'"),
            ("/etc/passwd", "absolute"),
            ("run7/link", "outside its import root"),
            ("out/secret", "outside its import root"),
            ("run7", "directory"),
            ("run7/nothing", "no file"),
            ("", "empty"),
            ("a\0b", "NUL"),
        ] {
            let e = roots.resolve(rel).unwrap_err();
            assert!(e.contains(words), "{rel:?}: {e}");
            assert!(
                !e.contains(dir.path().to_str().unwrap()),
                "{rel:?} leaks: {e}"
            );
        }
        let none = ImportRoots::new(&[]).unwrap();
        assert!(
            none.resolve("run7/single")
                .unwrap_err()
                .contains("no import roots")
        );
        assert!(ImportRoots::new(&[root.join("run7/single")]).is_err());
        assert!(ImportRoots::new(&[dir.path().join("missing")]).is_err());
        assert!(roots.root_of(&root.join("run7/single")).is_some());
        assert!(roots.root_of(&outside.join("secret")).is_none());
        assert!(roots.root_of(&root.join("run7/link")).is_none());
    }

    #[test]
    fn a_changed_file_is_told_from_a_touched_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("snap");
        std::fs::write(&path, b"particles").unwrap();
        let (bytes, mtime_ns) = stat(&path).unwrap();
        let expected = Expected {
            bytes,
            mtime_ns,
            sha256: hash_file(&path, |_| {}).unwrap(),
            shown: "run7/snap".into(),
        };
        assert!(check_unchanged(&path, &expected).is_ok());
        // Same bytes, a new modification time: the hash decides, and it agrees.
        let later = std::time::SystemTime::now() + Duration::from_secs(5);
        std::fs::File::options()
            .write(true)
            .open(&path)
            .unwrap()
            .set_modified(later)
            .unwrap();
        assert!(check_unchanged(&path, &expected).is_ok());
        // Same size, other bytes.
        std::fs::write(&path, b"particlez").unwrap();
        let e = check_unchanged(&path, &expected).unwrap_err();
        assert!(e.contains("run7/snap") && e.contains("SHA-256"), "{e}");
        // Another size.
        std::fs::write(&path, b"more particles").unwrap();
        let e = check_unchanged(&path, &expected).unwrap_err();
        assert!(e.contains("9 bytes then, 14 bytes now"), "{e}");
        std::fs::remove_file(&path).unwrap();
        assert!(check_unchanged(&path, &expected).is_err());
    }

    #[test]
    fn a_file_hashes_as_sha256() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("abc");
        std::fs::write(&path, b"abc").unwrap();
        let mut seen = 0;
        let sha = hash_file(&path, |n| seen = n).unwrap();
        assert_eq!(
            sha,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(seen, 3);
    }
}
