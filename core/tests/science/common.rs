//! What the physics tests share: the GADGET-4 fixture's files.

use std::fs::File;
use std::io::BufReader;

use ttt_core::analysis::LabelledSnapshot;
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
    read_snapshot(&format!("{FIXTURE}format1/{name}"))
}

/// A Gadget binary snapshot at `path`, dark matter, in Gadget's default units.
pub fn read_snapshot(path: &str) -> Snapshot {
    let (file, _) = gadget::read_file(&mut BufReader::new(File::open(path).unwrap())).unwrap();
    Snapshot::from_gadget(file, &SnapshotUnits::default(), 1).unwrap()
}

/// The six snapshots of the run, labelled by their nominal redshifts.
pub const LABELS: [(&str, &str); 6] = [
    ("z50", "snapshot_000"),
    ("z3", "snapshot_001"),
    ("z1.2", "snapshot_002"),
    ("z0.6", "snapshot_003"),
    ("z0.2", "snapshot_004"),
    ("z0", "snapshot_005"),
];

/// The snapshots `(label, file)` of `names`, read with [`snapshot`].
pub fn labelled(names: &[(&str, &str)]) -> Vec<LabelledSnapshot> {
    names
        .iter()
        .map(|(label, name)| LabelledSnapshot {
            label: (*label).into(),
            snapshot: snapshot(name),
        })
        .collect()
}
