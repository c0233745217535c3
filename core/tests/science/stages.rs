//! The pipeline's stages run apart: `combine` of the per-halo records of consecutive ranges of
//! haloes, each round-tripped through JSON, is the whole `run`'s document to the byte, with the
//! top-hat on the grid (whose radius set `prepare` fixes for all haloes), the fits, the third
//! order, calibrated stopping, a second collapse window and correlations with a further
//! selection.

use std::sync::Mutex;
use ttt_core::analysis::spec::{
    CollapseMass, CollapseSpec, CollapseWindow, JobSpec, SelectionSpec, TophatEvaluationSpec,
};

use ttt_core::analysis::{
    AnalysisError, LabelledMeta, LabelledSnapshot, PerHaloRecord, RunContext, SnapshotSource,
    combine, per_halo, prepare, run,
};
use ttt_core::progress::NoProgress;
use ttt_core::snapshot::Snapshot;

use crate::common::{LABELS, labelled};

fn fixture() -> Vec<LabelledSnapshot> {
    labelled(&LABELS)
}

/// The default spec (every method, third order, every stopping rule calibrated,
/// correlations), with the top-hat on the grid and a further correlation selection.
fn grid_spec() -> JobSpec {
    let mut spec = JobSpec::default();
    spec.haloes.softening = Some(0.011);
    spec.tophat.evaluation = TophatEvaluationSpec::Grid;
    if let Some(c) = spec.correlations.as_mut() {
        c.selections.push(SelectionSpec {
            snapshot: "z1.2".into(),
            min_particles: 20,
            max_particles: None,
        });
    }
    spec
}

fn round_trip(records: Vec<PerHaloRecord>) -> Vec<PerHaloRecord> {
    let text = serde_json::to_string(&records).unwrap();
    let back: Vec<PerHaloRecord> = serde_json::from_str(&text).unwrap();
    assert_eq!(back, records, "the records serialize losslessly");
    back
}

/// The document of `combine` over the pieces split at `cuts`, serialized.
fn pieces(snaps: &[LabelledSnapshot], spec: &JobSpec, cuts: &[usize]) -> String {
    let context = RunContext::default();
    let prepared = prepare(snaps, spec, &context, &NoProgress).unwrap();
    let n = prepared.n_haloes();
    let mut bounds = vec![0];
    bounds.extend(cuts.iter().map(|&k| k.min(n)));
    bounds.push(n);
    let records: Vec<PerHaloRecord> = bounds
        .windows(2)
        .flat_map(|w| round_trip(per_halo(&prepared, w[0]..w[1], &NoProgress).unwrap()))
        .collect();
    let result = combine(&prepared, &records, &NoProgress).unwrap();
    serde_json::to_string(&result).unwrap()
}

fn assert_pieces_make_the_whole(spec: &JobSpec) {
    let snaps = fixture();
    let whole = run(&snaps, spec, &RunContext::default(), &NoProgress).unwrap();
    let n = whole.haloes.len();
    assert!(n > 10, "{n} haloes");
    let whole = serde_json::to_string(&whole).unwrap();
    for cuts in [
        vec![0],
        vec![n],
        vec![1],
        vec![n / 2],
        vec![n - 1],
        vec![3, n / 3, n - 2],
    ] {
        assert!(
            pieces(&snaps, spec, &cuts) == whole,
            "the document of the pieces cut at {cuts:?} differs from the whole run's"
        );
    }
}

#[test]
fn pieces_of_the_halo_range_combine_to_the_whole_run() {
    assert_pieces_make_the_whole(&grid_spec());
}

#[test]
fn pieces_combine_to_the_whole_with_a_collapse_window_of_its_own() {
    let mut spec = grid_spec();
    spec.collapse = CollapseSpec {
        window: CollapseWindow::Gaussian,
        mass: CollapseMass::Fof,
    };
    assert_pieces_make_the_whole(&spec);
}

#[test]
fn records_out_of_order_or_missing_are_refused() {
    let snaps = fixture();
    let spec = grid_spec();
    let context = RunContext::default();
    let prepared = prepare(&snaps, &spec, &context, &NoProgress).unwrap();
    let n = prepared.n_haloes();
    let mut records = per_halo(&prepared, 0..n, &NoProgress).unwrap();
    let err = combine(&prepared, &records[1..], &NoProgress).unwrap_err();
    assert!(err.to_string().contains("per-halo records for"), "{err}");
    records.swap(0, 1);
    let err = combine(&prepared, &records, &NoProgress).unwrap_err();
    assert!(err.to_string().contains("in halo order"), "{err}");
    assert!(per_halo(&prepared, n..n + 1, &NoProgress).is_err());
}

/// A change made to a snapshot as it is read.
type Change = fn(&mut Snapshot);

/// The fixture's snapshots as a source that records its reads and may change one snapshot
/// after its header was given, as a file rewritten during a run would.
struct Recording {
    snaps: Vec<LabelledSnapshot>,
    reads: Mutex<Vec<usize>>,
    change: Option<(usize, Change)>,
}

impl Recording {
    fn new(change: Option<(usize, Change)>) -> Self {
        Self {
            snaps: fixture(),
            reads: Mutex::new(Vec::new()),
            change,
        }
    }
}

impl SnapshotSource for Recording {
    fn headers(&self) -> Result<Vec<LabelledMeta>, AnalysisError> {
        self.snaps.headers()
    }

    fn read(&self, i: usize) -> Result<Snapshot, AnalysisError> {
        self.reads.lock().unwrap().push(i);
        let mut snap = self.snaps[i].snapshot.clone();
        if let Some((at, change)) = self.change
            && at == i
        {
            change(&mut snap);
        }
        Ok(snap)
    }
}

#[test]
fn each_snapshot_is_read_once_and_only_the_haloes_members_are_kept() {
    let mut spec = grid_spec();
    spec.correlations = None;
    let source = Recording::new(None);
    let context = RunContext::default();
    let prepared = prepare(&source, &spec, &context, &NoProgress).unwrap();
    // The selection snapshot (z0, the last) first, then the IC, then the others in order.
    assert_eq!(*source.reads.lock().unwrap(), [5, 0, 1, 2, 3, 4]);
    let n = source.snaps[0].snapshot.n_particles();
    let held = prepared.particles_held();
    let members: usize = {
        let records = per_halo(&prepared, 0..prepared.n_haloes(), &NoProgress).unwrap();
        records.iter().map(|r| r.n_particles).sum()
    };
    for (label, k) in &held {
        assert_eq!(
            *k, members,
            "{label}: the members of the haloes, {k} of {n} particles"
        );
    }
    assert!(members < n / 2, "{members} of {n}");
    // And the run is the one made of whole snapshots (with a further correlation selection,
    // which keeps them whole) but for the correlations.
    let cut = {
        let records = per_halo(&prepared, 0..prepared.n_haloes(), &NoProgress).unwrap();
        serde_json::to_value(combine(&prepared, &records, &NoProgress).unwrap()).unwrap()
    };
    let mut whole_spec = grid_spec();
    whole_spec.correlations = grid_spec().correlations;
    let whole =
        serde_json::to_value(run(&fixture(), &whole_spec, &context, &NoProgress).unwrap()).unwrap();
    for key in [
        "snapshots",
        "lagrangian",
        "haloes",
        "tables",
        "histograms",
        "evolution",
    ] {
        assert_eq!(cut[key], whole[key], "{key}");
    }
}

#[test]
fn a_snapshot_of_no_role_is_not_read() {
    let mut spec = grid_spec();
    spec.correlations = None;
    spec.snapshots.others = Some(vec!["z3".into()]);
    let source = Recording::new(None);
    let context = RunContext::default();
    prepare(&source, &spec, &context, &NoProgress).unwrap();
    assert_eq!(*source.reads.lock().unwrap(), [5, 0, 1]);
}

#[test]
fn a_snapshot_that_is_not_what_its_header_said_is_refused() {
    let context = RunContext::default();
    let spec = JobSpec::default();
    let cases: [(usize, Change, &str); 3] = [
        (5, |s| s.scale_factor *= 1.01, "is not what its header said"),
        (2, |s| s.box_mpc_h *= 2.0, "is not what its header said"),
        (
            3,
            |s| {
                s.pos.pop();
            },
            "positions",
        ),
    ];
    for (at, change, want) in cases {
        let source = Recording::new(Some((at, change)));
        let err = prepare(&source, &spec, &context, &NoProgress)
            .err()
            .expect("refused");
        let msg = err.to_string();
        assert!(msg.contains(want) && msg.contains(LABELS[at].0), "{msg}");
    }
}

#[test]
fn pieces_combine_to_the_whole_when_only_the_members_are_kept() {
    let mut spec = grid_spec();
    if let Some(c) = spec.correlations.as_mut() {
        c.selections.clear();
    }
    assert_pieces_make_the_whole(&spec);
}
