//! The whole analysis of the real GADGET-4 run against the independent reference: every row of
//! Tables 1 and 2 it computes, the calibrated stopping fractions, and the per-halo stopping
//! times, plus the determinism and invariances of the result document.

// Vector components are indexed alongside their shifts and references.
#![allow(clippy::needless_range_loop)]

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
        // t_ta moves by the reference's rounded δ_ta = 1.0624 (see the per-halo test).
        let exact = if rule == "t_ta" {
            (ttt_core::cosmology::DELTA_TURNAROUND_EDS / 1.0624).powf(1.5)
        } else {
            1.0
        };
        assert!((ours * exact - f).abs() < 1e-6 * f, "{rule}: {ours} vs {f}");
    }
}

#[test]
fn per_halo_stopping_times_match_the_reference() {
    let result = analyse(&fixture(), &reference_spec());
    let text = std::fs::read_to_string(format!("{FIXTURE}/reference/unbound/haloes.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let n_fof: usize = f[col("n_fof")].parse().unwrap();
        let l_z0: [f64; 3] =
            ["x", "y", "z"].map(|c| f[col(&format!("Ltrue_z0_{c}"))].parse().unwrap());
        let h = result
            .haloes
            .iter()
            .filter(|h| h.n_fof == n_fof)
            .min_by(|a, b| {
                let d = |h: &&ttt_core::analysis::document::HaloRecord| {
                    let l = h.l_true["z0"];
                    (0..3).map(|i| (l[i] - l_z0[i]).powi(2)).sum::<f64>()
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let close = |ours: Option<f64>, name: &str| {
            let want: f64 = f[col(name)].parse().unwrap();
            match ours {
                Some(v) => assert!(
                    (v - want).abs() < 1e-6 * want.abs(),
                    "{name}: {v} vs {want}"
                ),
                None => assert!(want.is_infinite(), "{name}: undefined vs {want}"),
            }
        };
        close(h.delta0, "delta0");
        close(h.lambda1, "lambda1");
        // The reference takes δ_ta = 1.0624; the exact (3/20)(6π)^(2/3) = 1.0624097 moves
        // t_ta = (δ_ta/δ0)^(3/2) by 1.4e-5.
        let exact = (ttt_core::cosmology::DELTA_TURNAROUND_EDS / 1.0624).powf(1.5);
        close(h.t_ta_over_t0.map(|t| t / exact), "t_ta/t0");
        close(h.t_1d_over_t0, "t_1D/t0");
        assert_eq!(h.n_bound, f[col("n_bound")].parse::<usize>().unwrap());
    }
}

/// A pre-initial grid: every particle at its lattice site q, at rest.
fn pre_initial_grid(ic: &Snapshot) -> Snapshot {
    let lattice = ic.lattice().unwrap();
    let mut grid = ic.clone();
    grid.pos = ic
        .ids
        .iter()
        .map(|&id| lattice.lagrangian_position(id, ic.box_mpc_h))
        .collect();
    grid.vel = vec![[0.0; 3]; ic.ids.len()];
    grid
}

fn with_grid(mut snaps: Vec<LabelledSnapshot>) -> Vec<LabelledSnapshot> {
    let grid = pre_initial_grid(&snaps[0].snapshot);
    snaps.push(LabelledSnapshot {
        label: "q".into(),
        snapshot: grid,
    });
    snaps
}

fn grid_spec() -> JobSpec {
    let mut spec = reference_spec();
    spec.lagrangian = ttt_core::analysis::spec::LagrangianSpec::Snapshot { label: "q".into() };
    spec
}

/// The correlation bins, models and amplitudes of two runs agree to `tol` (relative, or
/// absolute for values below 1e-3).
/// (`errors`: the one-sigma errors too; a shift of the box moves haloes between jackknife
/// sub-volumes, so it changes them.)
fn assert_correlations_close(a: &AnalysisResult, b: &AnalysisResult, tol: f64, errors: bool) {
    let close = |x: f64, y: f64, what: &str| {
        assert!(
            (x - y).abs() <= tol * y.abs().max(1e-3),
            "{what}: {x} vs {y}"
        );
    };
    let opt = |x: Option<f64>, y: Option<f64>, what: &str| match (x, y) {
        (Some(x), Some(y)) => close(x, y, what),
        (x, y) => assert_eq!(x.is_some(), y.is_some(), "{what}"),
    };
    let (ca, cb) = (
        a.correlations.as_ref().unwrap(),
        b.correlations.as_ref().unwrap(),
    );
    assert_eq!(ca.sets.len(), cb.sets.len());
    for (sa, sb) in ca.sets.iter().zip(&cb.sets) {
        assert_eq!(sa.haloes, sb.haloes);
        close(sa.smoothing_radius, sb.smoothing_radius, "smoothing radius");
        for (va, vb) in sa.variants.iter().zip(&sb.variants) {
            assert_eq!(va.name, vb.name);
            for (ba, bb) in va.bins.iter().zip(&vb.bins) {
                let what = format!("{} r = {:.2}", va.name, ba.r);
                assert_eq!(ba.pairs, bb.pairs, "{what}");
                opt(ba.eta, bb.eta, &what);
                opt(ba.eta2, bb.eta2, &what);
                if errors {
                    opt(ba.eta_error, bb.eta_error, &what);
                    opt(ba.eta2_error, bb.eta2_error, &what);
                }
            }
        }
        for (ma, mb) in sa.models.iter().zip(&sb.models) {
            close(ma.sigma_m, mb.sigma_m, &format!("σ_M {}", ma.source));
            for (pa, pb) in ma.at_bins.iter().zip(&mb.at_bins) {
                close(pa.catelan_porciani, pb.catelan_porciani, "CP model");
            }
            for (fa, fb) in ma.fits.iter().zip(&mb.fits) {
                opt(
                    fa.amplitude.a,
                    fb.amplitude.a,
                    &format!("a of {}", fa.variant),
                );
            }
        }
        for (da, db) in sa.direct.iter().zip(&sb.direct) {
            let what = format!("direct a {} {}", da.spins, da.shear);
            opt(da.amplitude.map(|d| d.a), db.amplitude.map(|d| d.a), &what);
        }
    }
}

fn assert_tables_close(a: &AnalysisResult, b: &AnalysisResult, tol: f64) {
    for (ta, tb) in [
        (&a.tables.amplitude, &b.tables.amplitude),
        (&a.tables.angle, &b.tables.angle),
    ] {
        assert_eq!(ta.len(), tb.len());
        for (ra, rb) in ta.iter().zip(tb) {
            assert_eq!(ra.key, rb.key);
            let (ra, rb, key) = (&ra.summary, &rb.summary, &ra.key);
            assert_eq!(ra.n, rb.n);
            for (x, y) in [
                (ra.mean, rb.mean),
                (ra.p2_5, rb.p2_5),
                (ra.p15_9, rb.p15_9),
                (ra.p50, rb.p50),
                (ra.p84_1, rb.p84_1),
                (ra.p97_5, rb.p97_5),
            ] {
                assert!(
                    (x - y).abs() <= tol * y.abs().max(1e-3),
                    "{} {} z={} {:?}: {x} vs {y}",
                    key.comparison,
                    key.method,
                    key.z,
                    key.stopping
                );
            }
        }
    }
}

#[test]
fn a_pre_initial_grid_gives_the_lattice_result() {
    let lattice = analyse(&fixture(), &reference_spec());
    let grid = analyse(&with_grid(fixture()), &grid_spec());
    assert_eq!(grid.lagrangian.kind, "snapshot");
    assert!(!grid.lagrangian.cic_averaged);
    assert_tables_close(&lattice, &grid, 1e-12);
    assert_correlations_close(&lattice, &grid, 1e-12, true);
}

/// Applies `f` to every position (wrapped into the box) and `g` to every velocity.
fn transform(
    snaps: &[LabelledSnapshot],
    f: impl Fn([f64; 3], f64) -> [f64; 3],
    g: impl Fn([f64; 3]) -> [f64; 3],
) -> Vec<LabelledSnapshot> {
    snaps
        .iter()
        .map(|s| {
            let mut t = s.clone();
            let l = t.snapshot.box_mpc_h;
            for p in &mut t.snapshot.pos {
                *p = f(*p, l).map(|c| ttt_core::periodic::wrap(c, l));
            }
            for v in &mut t.snapshot.vel {
                *v = g(*v);
            }
            t
        })
        .collect()
}

#[test]
fn rotating_the_box_rotates_every_spin_and_leaves_the_tables() {
    // The cyclic permutation of the axes is a proper rotation (120° about the diagonal) that
    // maps the periodic box and its Fourier modes onto themselves.
    let base = with_grid(fixture());
    let rotated = transform(&base, |p, _| [p[2], p[0], p[1]], |v| [v[2], v[0], v[1]]);
    let a = analyse(&base, &grid_spec());
    let b = analyse(&rotated, &grid_spec());
    assert_tables_close(&a, &b, 1e-9);
    assert_correlations_close(&a, &b, 1e-9, true);
    assert_eq!(a.haloes.len(), b.haloes.len());
    for (ha, hb) in a.haloes.iter().zip(&b.haloes) {
        assert_eq!(ha.n_bound, hb.n_bound);
        for (key, la) in &ha.l_true {
            let lb = hb.l_true[key];
            let want = [la[2], la[0], la[1]];
            let norm = la.iter().map(|c| c * c).sum::<f64>().sqrt();
            for d in 0..3 {
                assert!(
                    (lb[d] - want[d]).abs() < 1e-9 * norm,
                    "{key}: {lb:?} vs {want:?}"
                );
            }
        }
        for (key, la) in &ha.l_model {
            let lb = hb.l_model[key];
            let norm = la.iter().map(|c| c * c).sum::<f64>().sqrt();
            let want = [la[2], la[0], la[1]];
            for d in 0..3 {
                assert!(
                    (lb[d] - want[d]).abs() < 1e-9 * norm,
                    "{key}: {lb:?} vs {want:?}"
                );
            }
        }
    }
}

#[test]
fn shifting_across_the_periodic_boundary_changes_nothing() {
    // A whole number of lattice spacings keeps the grid; many haloes now straddle the edges.
    let base = with_grid(fixture());
    let h = base[0].snapshot.box_mpc_h / 32.0;
    let shift = [13.0 * h, 7.0 * h, 29.0 * h];
    let moved = transform(&base, |p, _| [0, 1, 2].map(|d| p[d] + shift[d]), |v| v);
    let a = analyse(&base, &grid_spec());
    let b = analyse(&moved, &grid_spec());
    assert_tables_close(&a, &b, 1e-9);
    assert_correlations_close(&a, &b, 1e-9, false);
    for (ha, hb) in a.haloes.iter().zip(&b.haloes) {
        for d in 0..3 {
            let l = base[0].snapshot.box_mpc_h;
            let want = ttt_core::periodic::wrap(ha.q_bar[d] + shift[d], l);
            let diff = ttt_core::periodic::min_image(hb.q_bar[d] - want, l);
            assert!(diff.abs() < 1e-9, "q̄ {:?} vs {:?}", hb.q_bar, ha.q_bar);
        }
    }
}

#[test]
fn particle_order_does_not_matter() {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let base = fixture();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let shuffled: Vec<LabelledSnapshot> = base
        .iter()
        .map(|s| {
            let mut t = s.clone();
            let mut order: Vec<usize> = (0..t.snapshot.ids.len()).collect();
            order.shuffle(&mut rng);
            let snap = &s.snapshot;
            t.snapshot.pos = order.iter().map(|&i| snap.pos[i]).collect();
            t.snapshot.vel = order.iter().map(|&i| snap.vel[i]).collect();
            t.snapshot.ids = order.iter().map(|&i| snap.ids[i]).collect();
            t
        })
        .collect();
    let a = analyse(&base, &reference_spec());
    let b = analyse(&shuffled, &reference_spec());
    assert_tables_close(&a, &b, 1e-9);
    assert_correlations_close(&a, &b, 1e-9, true);
}

#[test]
fn the_same_inputs_give_the_same_bytes() {
    let snaps = fixture();
    let spec = reference_spec();
    let once = serde_json::to_string(&analyse(&snaps, &spec)).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let serial = pool.install(|| serde_json::to_string(&analyse(&snaps, &spec)).unwrap());
    assert_eq!(once, serial);
    assert_eq!(
        once,
        serde_json::to_string(&analyse(&snaps, &spec)).unwrap()
    );
    // And the document reads back as itself.
    let back: AnalysisResult = serde_json::from_str(&once).unwrap();
    assert_eq!(serde_json::to_string(&back).unwrap(), once);
}

#[test]
fn einstein_de_sitter_growth_is_proportional_to_time() {
    let result = analyse(&fixture(), &reference_spec());
    let a_ic = result.snapshots[0].scale_factor;
    for (p, s) in result.evolution.points.iter().zip(&result.snapshots) {
        let want = (s.scale_factor / a_ic).powf(1.5);
        assert!(
            (p.linear_growth_from_ic - want).abs() < 1e-12 * want,
            "{}: {} vs {want}",
            p.label,
            p.linear_growth_from_ic
        );
    }
}

#[test]
fn bad_inputs_are_named_errors() {
    let err = |snaps: &[LabelledSnapshot], spec: &JobSpec| {
        run(snaps, spec, &RunContext::default(), &NoProgress)
            .unwrap_err()
            .to_string()
    };
    let base = fixture();
    // IDs that do not match: one particle of z0.6 relabelled.
    let mut broken = base.clone();
    let id = broken[3].snapshot.ids[100];
    broken[3].snapshot.ids[100] = id + 1_000_000;
    let msg = err(&broken, &reference_spec());
    assert!(
        msg.contains("z0.6") && msg.contains("same particle IDs"),
        "{msg}"
    );
    // An evolved snapshot as the ICs: not near the lattice.
    let mut spec = reference_spec();
    spec.snapshots.ic = Some("z1.2".into());
    let msg = err(&base, &spec);
    assert!(msg.contains("not near the ID lattice"), "{msg}");
    // A role naming a missing label.
    let mut spec = reference_spec();
    spec.snapshots.others = Some(vec!["z7".into()]);
    let msg = err(&base, &spec);
    assert!(
        msg.contains("snapshots.others[0]") && msg.contains("z7"),
        "{msg}"
    );
    // One snapshot only.
    let msg = err(&base[..1], &reference_spec());
    assert!(msg.contains("at least two snapshots"), "{msg}");
    // A truncated snapshot (a particle fewer).
    let mut short = base.clone();
    short[1].snapshot.pos.pop();
    short[1].snapshot.vel.pop();
    short[1].snapshot.ids.pop();
    let msg = err(&short, &reference_spec());
    assert!(
        msg.contains("z3") && msg.contains("same particles"),
        "{msg}"
    );
}
