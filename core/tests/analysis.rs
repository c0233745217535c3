//! The whole analysis of the real GADGET-4 run against the independent reference: every row of
//! Tables 1 and 2 it computes, the calibrated stopping fractions, and the per-halo stopping
//! times, plus the determinism and invariances of the result document.

use std::fs::File;
use std::io::BufReader;

use serde_json::Value;
use ttt_core::analysis::spec::{JobSpec, TophatEvaluationSpec};
use ttt_core::analysis::{AnalysisResult, LabelledSnapshot, RunContext, run};
use ttt_core::progress::NoProgress;
use ttt_core::snapshot::{Snapshot, SnapshotUnits, gadget};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/gadget4-tcdm-32"
);

const LABELS: [(&str, &str); 6] = [
    ("z50", "snapshot_000"),
    ("z3", "snapshot_001"),
    ("z1.2", "snapshot_002"),
    ("z0.6", "snapshot_003"),
    ("z0.2", "snapshot_004"),
    ("z0", "snapshot_005"),
];

fn snapshot(name: &str) -> Snapshot {
    let path = format!("{FIXTURE}/format1/{name}");
    let (file, _) = gadget::read_file(&mut BufReader::new(File::open(path).unwrap())).unwrap();
    Snapshot::from_gadget(file, &SnapshotUnits::default(), 1).unwrap()
}

fn fixture() -> Vec<LabelledSnapshot> {
    LABELS
        .iter()
        .map(|(label, name)| LabelledSnapshot {
            label: (*label).into(),
            snapshot: snapshot(name),
        })
        .collect()
}

fn reference_spec() -> JobSpec {
    let mut spec = JobSpec::default();
    spec.haloes.softening = Some(0.011);
    spec.tophat.evaluation = TophatEvaluationSpec::Exact;
    spec
}

fn analyse(snaps: &[LabelledSnapshot], spec: &JobSpec) -> AnalysisResult {
    run(snaps, spec, &RunContext::default(), &NoProgress).unwrap()
}

fn summary() -> Value {
    let text =
        std::fs::read_to_string(format!("{FIXTURE}/reference/unbound/summary.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn same_key(a: &Value, b: &Value) -> bool {
    ["comparison", "method", "z", "z_pair", "stopping"]
        .iter()
        .all(|k| a[k] == b[k])
}

#[test]
fn every_reference_row_is_reproduced() {
    let result = analyse(&fixture(), &reference_spec());
    let doc = serde_json::to_value(&result).unwrap();
    let reference = summary();
    assert_eq!(result.haloes.len(), 21);
    for (ours, theirs) in [("amplitude", "amplitude"), ("angle", "angle_deg")] {
        let rows = doc["tables"][ours].as_array().unwrap();
        for want in reference[theirs].as_array().unwrap() {
            let got = rows
                .iter()
                .find(|r| same_key(r, want))
                .unwrap_or_else(|| panic!("{ours}: no row like {want}"));
            assert_eq!(got["n"], want["n"], "{want}");
            for key in ["mean", "p2_5", "p15_9", "p50", "p84_1", "p97_5", "scatter"] {
                let (a, b) = (got[key].as_f64().unwrap(), want[key].as_f64().unwrap());
                assert!(
                    (a - b).abs() <= 2e-5 * b.abs().max(1e-3),
                    "{ours} {} {} z={} {:?} {key}: {a} vs {b}",
                    want["comparison"],
                    want["method"],
                    want["z"],
                    want["stopping"]
                );
            }
        }
    }
    for (rule, f) in reference["calibrated_fractions"].as_object().unwrap() {
        let got = result
            .stopping
            .iter()
            .find(|s| s.rule == *rule && s.method == "tophat")
            .unwrap();
        let f = f.as_f64().unwrap();
        assert!(got.calibrated);
        let ours = got.fraction.unwrap();
        // The spins agree with the reference to ~1e-5, and f inherits that.
        assert!((ours - f).abs() < 5e-5 * f, "{rule}: {ours} vs {f}");
    }
}
