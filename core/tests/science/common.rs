//! What the physics tests share: the GADGET-4 fixture's files.

use std::fs::File;
use std::io::BufReader;

use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{Snapshot, SnapshotUnits};

/// The fixture directory, with a trailing slash (`format!("{FIXTURE}format1/snapshot_000")`).
pub const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/gadget4-tcdm-32/"
);

/// A binary format-1 snapshot of the fixture (`snapshot_000` … `snapshot_005`), dark matter, in
/// Gadget's default units.
pub fn snapshot(name: &str) -> Snapshot {
    let path = format!("{FIXTURE}format1/{name}");
    let (file, _) = gadget::read_file(&mut BufReader::new(File::open(path).unwrap())).unwrap();
    Snapshot::from_gadget(file, &SnapshotUnits::default(), 1).unwrap()
}
