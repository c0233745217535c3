//! The pipeline's stages run apart: `combine` of the per-halo records of consecutive ranges of
//! haloes, each round-tripped through JSON, is the whole `run`'s document to the byte, with the
//! top-hat on the grid (whose radius set `prepare` fixes for all haloes), the fits, the third
//! order, calibrated stopping, a second collapse window and correlations with a further
//! selection.

use ttt_core::analysis::spec::{
    CollapseMass, CollapseSpec, CollapseWindow, JobSpec, SelectionSpec, TophatEvaluationSpec,
};
use ttt_core::analysis::{
    LabelledSnapshot, PerHaloRecord, RunContext, combine, per_halo, prepare, run,
};
use ttt_core::progress::NoProgress;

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
