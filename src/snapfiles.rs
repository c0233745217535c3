//! Opening Gadget snapshots on disk: a single file, or a multi-file set `base.0`, `base.1`, …
//! named by its base path (or by any of its parts).

use std::ffi::OsString;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{GadgetFile, Layout};

/// Read buffer per file: big enough that the record-by-record reads stream.
const BUF_BYTES: usize = 1 << 20;

/// Reads a snapshot: `path` is a single file, a multi-file base path whose parts `path.0`,
/// `path.1`, … exist, or one such part. Parts are combined into one [`GadgetFile`]; the number
/// of files read is returned alongside the layout of part 0.
///
/// # Errors
/// When nothing is found at `path` (nor at `path.0`), a part named by part 0's `num_files` is
/// missing, the parts' layouts differ, or a file cannot be read or decoded; every message
/// names the path concerned.
pub fn open_snapshot(path: &Path) -> Result<(GadgetFile, Layout, usize)> {
    if path.is_file() {
        let (file, layout) = read_one(path)?;
        if file.header.num_files <= 1 {
            return Ok((file, layout, 1));
        }
        return match part_base(path) {
            Some(base) => open_parts(&base),
            None => bail!(
                "{} says it is one of {} files, but its name does not end in .<part>",
                path.display(),
                file.header.num_files
            ),
        };
    }
    if part_path(path, 0).is_file() {
        return open_parts(path);
    }
    bail!(
        "no snapshot at {} (neither a file nor a multi-file base with {})",
        path.display(),
        part_path(path, 0).display()
    )
}

/// Reads a snapshot from its part files given in part order (as the service stores them, under
/// content addresses rather than `base.N` names); one path is a single-file snapshot.
///
/// # Errors
/// When there are no paths, a file cannot be read or decoded (named), or the parts do not fit
/// together.
pub fn open_part_files(paths: &[PathBuf]) -> Result<GadgetFile> {
    let mut parts = Vec::with_capacity(paths.len());
    for p in paths {
        parts.push(read_one(p)?.0);
    }
    if parts.len() == 1 {
        return Ok(parts.remove(0));
    }
    if parts.is_empty() {
        bail!("a snapshot needs at least one part file");
    }
    gadget::combine(parts).context("combining the snapshot's parts")
}

/// The files that make up the snapshot at `path`, in part order (as [`open_snapshot`] reads
/// them): the file itself, or every part `base.0`, `base.1`, … of a multi-file set.
pub fn snapshot_parts(path: &Path) -> Vec<PathBuf> {
    let base = match (path.is_file(), part_base(path)) {
        (true, Some(base)) if part_path(&base, 1).is_file() => base,
        (true, _) => return vec![path.to_path_buf()],
        (false, _) => path.to_path_buf(),
    };
    (0..)
        .map(|i| part_path(&base, i))
        .take_while(|p| p.is_file())
        .collect()
}

/// SHA-256 (hex) of the bytes of `files`, concatenated in order.
///
/// # Errors
/// A file that cannot be read, named.
pub fn sha256_of(files: &[PathBuf]) -> Result<String> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; BUF_BYTES];
    for path in files {
        let mut f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
        loop {
            let k = f
                .read(&mut buf)
                .with_context(|| format!("reading {}", path.display()))?;
            if k == 0 {
                break;
            }
            hasher.update(&buf[..k]);
        }
    }
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// `base.i`.
fn part_path(base: &Path, i: usize) -> PathBuf {
    let mut s = OsString::from(base.as_os_str());
    s.push(format!(".{i}"));
    PathBuf::from(s)
}

/// `base` for a path `base.<digits>`.
fn part_base(path: &Path) -> Option<PathBuf> {
    let ext = path.extension()?.to_str()?;
    (!ext.is_empty() && ext.bytes().all(|b| b.is_ascii_digit())).then(|| path.with_extension(""))
}

fn open_reader(path: &Path) -> Result<BufReader<File>> {
    let f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    Ok(BufReader::with_capacity(BUF_BYTES, f))
}

fn read_one(path: &Path) -> Result<(GadgetFile, Layout)> {
    let mut r = open_reader(path)?;
    gadget::read_file(&mut r).with_context(|| format!("reading {}", path.display()))
}

fn open_parts(base: &Path) -> Result<(GadgetFile, Layout, usize)> {
    let first = part_path(base, 0);
    let (header, layout) = gadget::read_header(&mut open_reader(&first)?)
        .with_context(|| format!("reading {}", first.display()))?;
    let n = usize::try_from(header.num_files.max(1)).unwrap_or(1);
    let mut parts = Vec::with_capacity(n);
    for i in 0..n {
        let p = part_path(base, i);
        if !p.is_file() {
            bail!(
                "part {i} of the {n}-file snapshot {} is missing: no file {}",
                base.display(),
                p.display()
            );
        }
        let (file, part_layout) = read_one(&p)?;
        if part_layout != layout {
            bail!(
                "{} is laid out as {part_layout:?}, but part 0 as {layout:?}",
                p.display()
            );
        }
        parts.push(file);
    }
    let combined = gadget::combine(parts)
        .with_context(|| format!("combining the {n} parts of {}", base.display()))?;
    Ok((combined, layout, n))
}

/// The `manifest.json` of a demo universe beside `path`, if there is one that lists this file
/// (so a stray manifest never applies to someone else's snapshot).
///
/// # Errors
/// A manifest that lists the file but cannot be read or parsed.
pub fn sidecar_manifest(path: &Path) -> anyhow::Result<Option<ttt_core::synth::Manifest>> {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return Ok(None);
    };
    let manifest_path = path.with_file_name("manifest.json");
    let Ok(text) = std::fs::read_to_string(&manifest_path) else {
        return Ok(None);
    };
    let manifest: ttt_core::synth::Manifest = serde_json::from_str(&text)
        .with_context(|| format!("cannot parse {}", manifest_path.display()))?;
    Ok(manifest
        .outputs
        .iter()
        .any(|o| o.file == name)
        .then_some(manifest))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ttt_core::snapshot::{Endian, Format};

    const FIXTURE: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/gadget4-tcdm-32/"
    );

    fn write_parts(dir: &Path, name: &str, file: &GadgetFile, k: usize) -> PathBuf {
        let layout = Layout {
            format: Format::Two,
            endian: Endian::Big,
            float_bytes: 4,
            id_bytes: 4,
        };
        let base = dir.join(name);
        for (i, part) in gadget::split(file, k).iter().enumerate() {
            let mut out = std::io::BufWriter::new(File::create(part_path(&base, i)).unwrap());
            gadget::write_file(&mut out, part, layout).unwrap();
        }
        base
    }

    #[test]
    fn single_file() {
        let (f, layout, n) =
            open_snapshot(Path::new(&format!("{FIXTURE}format1/snapshot_001"))).expect("fixture");
        assert_eq!(n, 1);
        assert_eq!(layout.format, Format::One);
        assert_eq!(f.ids.len(), 32 * 32 * 32);
    }

    #[test]
    fn multi_file_by_base_and_by_part() {
        let (f, _, _) =
            open_snapshot(Path::new(&format!("{FIXTURE}format2/snapshot_005"))).expect("fixture");
        let dir = tempfile::tempdir().unwrap();
        let base = write_parts(dir.path(), "snap_005", &f, 3);
        let (g, layout, n) = open_snapshot(&base).expect("multi-file");
        assert_eq!((n, layout.endian), (3, Endian::Big));
        assert_eq!(g, f);
        let (h, _, n) = open_snapshot(&part_path(&base, 2)).expect("by part");
        assert_eq!((n, h), (3, f));
    }

    #[test]
    fn missing_part_and_missing_file_name_the_path() {
        let (f, _, _) =
            open_snapshot(Path::new(&format!("{FIXTURE}format1/snapshot_000"))).expect("fixture");
        let dir = tempfile::tempdir().unwrap();
        let base = write_parts(dir.path(), "snap", &f, 3);
        std::fs::remove_file(part_path(&base, 1)).unwrap();
        let msg = format!("{:#}", open_snapshot(&base).unwrap_err());
        assert!(msg.contains("snap.1") && msg.contains("missing"), "{msg}");

        let nowhere = dir.path().join("nothing_here");
        let msg = format!("{:#}", open_snapshot(&nowhere).unwrap_err());
        assert!(msg.contains("nothing_here"), "{msg}");

        let text = dir.path().join("notes.txt");
        std::fs::write(&text, "not a snapshot\n").unwrap();
        let msg = format!("{:#}", open_snapshot(&text).unwrap_err());
        assert!(
            msg.contains("notes.txt") && msg.contains("not a Gadget"),
            "{msg}"
        );
    }
}
