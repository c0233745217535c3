//! The whole analysis of the real GADGET-4 run against the independent reference: every row of
//! Tables 1 and 2 it computes, the calibrated stopping fractions, and the per-halo stopping
//! times, plus the determinism and invariances of the result document.

// Vector components are indexed alongside their shifts and references.
#![allow(clippy::needless_range_loop)]

use serde_json::Value;
use ttt_core::analysis::spec::{CosmologySpec, HeaderCosmology, JobSpec, TophatEvaluationSpec};
use ttt_core::analysis::{AnalysisResult, LabelledSnapshot, RunContext, run};
use ttt_core::progress::NoProgress;
use ttt_core::snapshot::Snapshot;

use crate::common::{FIXTURE, LABELS, labelled, read_snapshot};

fn fixture() -> Vec<LabelledSnapshot> {
    labelled(&LABELS)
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

fn summary(selection: &str) -> Value {
    let text =
        std::fs::read_to_string(format!("{FIXTURE}reference/{selection}/summary.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Whether our row `a` is the reference's row `b`. The reference writes `null` where no
/// growth is involved, and a row per stopping rule in the angle table too, where ours gives
/// the rule-independent angle once: there a rule's row is the one grown until selection.
fn same_key(a: &Value, b: &Value, table: &str) -> bool {
    let stopping = match b["stopping"].as_str() {
        None => "none",
        Some(_) if table == "angle" => "none",
        Some(rule) => rule,
    };
    a["stopping"] == stopping
        && ["comparison", "method", "z", "z_pair"]
            .iter()
            .all(|k| a[k] == b[k])
}

/// Every row of the reference's `summary.json` for `selection`, and its calibrated stopping
/// fractions, in `result`.
fn assert_reference_rows(result: &AnalysisResult, selection: &str) {
    let doc = serde_json::to_value(result).unwrap();
    let reference = summary(selection);
    assert_eq!(
        result.haloes.len() as u64,
        reference["n_haloes"].as_u64().unwrap(),
        "{selection}"
    );
    for (ours, theirs) in [("amplitude", "amplitude"), ("angle", "angle_deg")] {
        let rows = doc["tables"][ours].as_array().unwrap();
        for want in reference[theirs].as_array().unwrap() {
            let got = rows
                .iter()
                .find(|r| same_key(r, want, ours))
                .unwrap_or_else(|| panic!("{selection} {ours}: no row like {want}"));
            assert_eq!(got["n"], want["n"], "{selection} {want}");
            for key in ["mean", "p2_5", "p15_9", "p50", "p84_1", "p97_5", "scatter"] {
                let (a, b) = (got[key].as_f64().unwrap(), want[key].as_f64().unwrap());
                assert!(
                    (a - b).abs() <= 2e-5 * b.abs().max(1e-3),
                    "{selection} {ours} {} {} z={} {:?} {key}: {a} vs {b}",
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
        assert!(
            (ours * exact - f).abs() < 1e-6 * f,
            "{selection} {rule}: {ours} vs {f}"
        );
    }
}

#[test]
fn every_reference_row_is_reproduced() {
    let result = analyse(&fixture(), &reference_spec());
    assert_eq!(result.haloes.len(), 21);
    assert_reference_rows(&result, "unbound");
}

#[test]
fn every_reference_row_without_unbinding_is_reproduced() {
    // The same selection on the FoF groups as they are (N = N_fof): 22 haloes.
    let mut spec = reference_spec();
    spec.haloes.unbind = false;
    let result = analyse(&fixture(), &spec);
    assert_eq!(result.haloes.len(), 22);
    assert_reference_rows(&result, "fof-only");
}

#[test]
fn per_halo_records_match_the_reference() {
    let result = analyse(&fixture(), &reference_spec());
    let text = std::fs::read_to_string(format!("{FIXTURE}reference/unbound/haloes.csv")).unwrap();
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

        // The production record's spins, true at every snapshot and modelled by every method,
        // against the reference's.
        let vec3 = |name: &str| -> [f64; 3] {
            ["x", "y", "z"].map(|c| f[col(&format!("{name}_{c}"))].parse().unwrap())
        };
        let rel = |a: &[f64; 3], b: &[f64; 3]| {
            let d: f64 = (0..3).map(|i| (a[i] - b[i]).powi(2)).sum();
            let n: f64 = b.iter().map(|v| v * v).sum();
            (d / n).sqrt()
        };
        let q_bar = vec3("qbar");
        for d in 0..3 {
            assert!((h.q_bar[d] - q_bar[d]).abs() < 1e-9, "n_fof {n_fof}: q̄");
        }
        for (label, l) in &h.l_true {
            let want = vec3(&format!("Ltrue_{label}"));
            assert!(
                rel(l, &want) < 1e-5,
                "n_fof {n_fof}: L_true {label} {l:?} vs {want:?}"
            );
        }
        for (method, column, tolerance) in [
            ("tophat", "Lm1", 1e-6),
            ("fit_total", "Lm2", 1e-5),
            ("fit_external", "Lm3", 1e-6),
        ] {
            let (got, want) = (h.l_model[method], vec3(column));
            assert!(
                rel(&got, &want) < tolerance,
                "n_fof {n_fof}: {method} {got:?} vs {column} {want:?}"
            );
        }
        let third = h
            .l_third
            .expect("the default spec has the third-order term");
        let want = vec3("Lm1_3rd");
        assert!(
            rel(&third, &want) < 1e-6,
            "n_fof {n_fof}: third order {third:?} vs {want:?}"
        );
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
    // An evolved snapshot taken as the ICs because it is the earliest: z = 3 is 1.9 spacings
    // rms from its lattice site, and ICs stay below one.
    let msg = err(&base[1..], &reference_spec());
    assert!(
        msg.contains("\"z3\", the earliest snapshot, does not look like initial conditions")
            && msg.contains("snapshots.ic"),
        "{msg}"
    );
    // A role naming a missing label.
    let mut spec = reference_spec();
    spec.snapshots.others = Some(vec!["z7".into()]);
    let msg = err(&base, &spec);
    assert!(
        msg.contains("snapshots.others[0]") && msg.contains("z7"),
        "{msg}"
    );
    // A ΛCDM cosmology stated for this Einstein–de Sitter run (its headers say Omega0 = 1,
    // OmegaLambda = 0, HubbleParam = 0.5) once ran, with the top-hat mean at 0.58 for 1.05.
    let mut spec = reference_spec();
    spec.cosmology = Some(CosmologySpec {
        omega_m: 0.3,
        omega_lambda: 0.7,
        h: 0.7,
        headers: HeaderCosmology::Check,
    });
    let msg = err(&base, &spec);
    assert!(
        msg.contains(
            "has Ω_m = 0.3, Ω_Λ = 0.7, h = 0.7 but snapshot \"z50\"'s header says \
                      Omega0 = 1, OmegaLambda = 0, HubbleParam = 0.5"
        ) && msg.contains("cosmology.headers = \"ignore\""),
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

#[test]
fn an_ic_snapshot_the_spec_names_is_trusted_with_a_warning() {
    // The user says z = 3 is the ICs: it runs, and the document says its displacements are
    // unusually large; taken as the earliest instead, it was refused (above).
    let mut spec = reference_spec();
    spec.snapshots.ic = Some("z3".into());
    let result = analyse(&fixture()[1..], &spec);
    let rms = result.lagrangian.rms_displacement_over_spacing;
    assert!((1.0..1.5).contains(&rms), "{rms}");
    assert!(
        result
            .warnings
            .iter()
            .any(|w| w.contains("\"z3\" against its ID lattice")
                && w.contains("do not look like initial conditions")),
        "{:?}",
        result.warnings
    );
    // The real ICs carry no such warning.
    let result = analyse(&fixture(), &reference_spec());
    assert!(
        !result
            .warnings
            .iter()
            .any(|w| w.contains("unusually large")),
        "{:?}",
        result.warnings
    );
}

/// Particles on a 256³ lattice in the paper's 84.55 Mpc/h box displaced by a Gaussian τCDM
/// Zel'dovich field scaled to `rms` spacings (3-D), with IDs from `id_offset` in the order
/// `order` of the sites (x slowest) and sites at cell centres when `half_cell`; the particles
/// are stored in a scrambled order. Returns the snapshot and its lattice sites, by particle.
fn displaced_lattice(
    disp: &[Vec<f64>; 3],
    n: usize,
    id_of_site: impl Fn(usize) -> u64,
    half_cell: bool,
) -> (Snapshot, Vec<[f64; 3]>) {
    let l = PAPER_BOX;
    let h = l / n as f64;
    let sites = n * n * n;
    // A stride coprime with n³ scrambles the file order.
    let order = (0..sites).map(|k| (k * 7_919_993) % sites);
    let shift = if half_cell { 0.5 * h } else { 0.0 };
    let mut pos = Vec::with_capacity(sites);
    let mut q = Vec::with_capacity(sites);
    let mut ids = Vec::with_capacity(sites);
    for site in order {
        let qs = ttt_core::synth::ic::lattice_site(site, n, l).map(|c| c + shift);
        pos.push([0, 1, 2].map(|d| (qs[d] + disp[d][site]).rem_euclid(l)));
        q.push(qs);
        ids.push(id_of_site(site));
    }
    let snap = Snapshot {
        redshift: 50.0,
        scale_factor: 1.0 / 51.0,
        box_mpc_h: l,
        omega_m: 1.0,
        omega_lambda: 0.0,
        h: 0.5,
        particle_type: 1,
        vel: vec![[0.0; 3]; sites],
        pos,
        ids,
        mass: ttt_core::snapshot::ParticleMass::Uniform(1e10),
    };
    (snap, q)
}

const PAPER_BOX: f64 = 84.55;

#[test]
fn paper_scale_initial_conditions_are_accepted_and_conventions_found() {
    use ttt_core::analysis::check_lagrangian;
    use ttt_core::snapshot::LatticeOrder;

    let n = 256;
    let spacing = PAPER_BOX / n as f64;
    let spectrum = ttt_core::spectrum::PowerSpectrum::tau_cdm();
    let delta = ttt_core::synth::ic::gaussian_field_k(n, PAPER_BOX, 15, |k| spectrum.power(k));
    let mut disp = ttt_core::synth::ic::displacement_from_density(&delta, n, PAPER_BOX);
    drop(delta);
    // Scale to 0.3 spacings rms: the paper's box and lattice at z ≈ 50.
    let rms = (disp.iter().flatten().map(|s| s * s).sum::<f64>() / (n * n * n) as f64).sqrt();
    let scale = 0.3 * spacing / rms;
    disp.iter_mut().flatten().for_each(|s| *s *= scale);

    let labelled = |label: &str, snapshot: Snapshot| LabelledSnapshot {
        label: label.into(),
        snapshot,
    };
    let x_slowest = |site: usize| site as u64 + 1;
    let (ic, q) = displaced_lattice(&disp, n, x_slowest, false);
    let ic = labelled("z50", ic);
    // As Zel'dovich ICs have, some particles lie beyond half a spacing of their site.
    let (info, warning) = check_lagrangian(&ic, None, false).expect("ICs from the lattice");
    assert!(
        (info.rms_displacement_over_spacing - 0.3).abs() < 1e-9,
        "{info:?}"
    );
    assert!(info.fraction_within_half_spacing < 0.99, "{info:?}");
    assert!(info.max_displacement_over_spacing > 0.5, "{info:?}");
    assert_eq!(warning, None);
    let conv = info.convention.expect("a lattice");
    assert_eq!(
        (conv.n_side, conv.id_offset, conv.order, conv.half_cell),
        (256, 1, LatticeOrder::XSlowest, false)
    );
    assert_eq!(info.grid, 256);
    let lattice = ic.snapshot.lattice().unwrap();
    assert_eq!(lattice.crossed_fraction, 0.0, "{lattice:?}");
    assert!(lattice.looks_like_displaced_lattice(), "{lattice:?}");

    // A pre-initial grid of the exact sites, in another order, gives the same q.
    let mut grid = ic.snapshot.clone();
    grid.pos = q;
    grid.pos.reverse();
    grid.ids.reverse();
    let grid = labelled("q", grid);
    let (info, warning) = check_lagrangian(&ic, Some(&grid), false).expect("ICs from q");
    assert!(
        (info.rms_displacement_over_spacing - 0.3).abs() < 1e-9,
        "{info:?}"
    );
    assert_eq!(
        (info.kind.as_str(), info.grid, info.cic_averaged),
        ("snapshot", 256, false)
    );
    assert_eq!(warning, None);
    drop(grid);

    // IDs from 0 at cell centres, z slowest, are found as such.
    let z_slowest = |site: usize| {
        let (i, j, k) = (site / (n * n), (site / n) % n, site % n);
        ((k * n + j) * n + i) as u64
    };
    let (shifted, _) = displaced_lattice(&disp, n, z_slowest, true);
    let (info, _) = check_lagrangian(&labelled("z50", shifted), None, false).unwrap();
    let conv = info.convention.unwrap();
    assert_eq!(
        (conv.id_offset, conv.order, conv.half_cell),
        (0, LatticeOrder::ZSlowest, true)
    );
    assert!(
        (info.rms_displacement_over_spacing - 0.3).abs() < 1e-9,
        "{info:?}"
    );

    // Shuffled IDs follow no convention: refused, whatever the role.
    let shuffled = |site: usize| ((site * 1_000_003) % (n * n * n)) as u64 + 1;
    let (scrambled, _) = displaced_lattice(&disp, n, shuffled, false);
    let scrambled = labelled("z50", scrambled);
    for named in [false, true] {
        let msg = check_lagrangian(&scrambled, None, named)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("unwrapped across the periodic box")
                && msg.contains("follow none of the lattice conventions"),
            "{msg}"
        );
    }
}

#[test]
fn the_fixture_ics_are_ics_and_its_z3_is_not() {
    use ttt_core::analysis::check_lagrangian;
    let snaps = fixture();
    let (info, warning) = check_lagrangian(&snaps[0], None, false).unwrap();
    assert!(info.rms_displacement_over_spacing < 0.2, "{info:?}");
    assert_eq!(warning, None);
    let z3 = &snaps[1];
    let c = z3.snapshot.lattice().unwrap();
    assert!(!c.looks_like_displaced_lattice(), "{c:?}");
    assert!(
        (1.0..1.5).contains(&c.rms_displacement_over_spacing),
        "{c:?}"
    );
    assert!(
        c.crossed_fraction > 10.0 * ttt_core::snapshot::lattice::IC_MAX_CROSSED_FRACTION,
        "{c:?}"
    );
    let c50 = snaps[0].snapshot.lattice().unwrap();
    assert_eq!(c50.crossed_fraction, 0.0, "{c50:?}");
    let msg = check_lagrangian(z3, None, false).unwrap_err().to_string();
    assert!(
        msg.contains("does not look like initial conditions"),
        "{msg}"
    );
    // Named, it is trusted with a warning; so is a pre-initial grid that gives its q.
    let (_, warning) = check_lagrangian(z3, None, true).unwrap();
    assert!(
        warning
            .unwrap()
            .contains("do not look like initial conditions")
    );
    let grid = LabelledSnapshot {
        label: "q".into(),
        snapshot: pre_initial_grid(&snaps[0].snapshot),
    };
    let (info, warning) = check_lagrangian(z3, Some(&grid), false).unwrap();
    assert_eq!(info.kind, "snapshot");
    assert!(
        warning
            .unwrap()
            .contains("against the Lagrangian positions of \"q\"")
    );
    // A pre-initial snapshot missing a particle of the ICs is refused by name.
    let mut short = grid.clone();
    short.snapshot.ids[7] = 10_000_000;
    let msg = check_lagrangian(&snaps[0], Some(&short), false)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("\"q\""), "{msg}");
}

/// The candidate definitions of the per-halo stopping times on a large run (issue: the paper's
/// calibrated fractions 0.56 t_ta and 0.39 t_1D): for each way of measuring the proto-halo's
/// linear δ0 and λ1, their distributions and the calibrated fractions of the top-hat TTT spin.
/// Run with `TTT_STOPPING_RUN=<ttt synth dir> TTT_STOPPING_DOC=<its default analysis document>
/// cargo test --release -p ttt-core --test analysis -- --ignored --nocapture stopping_candidates`.
#[test]
#[ignore = "needs a large run and its result document; prints the comparison"]
fn stopping_candidates() {
    use ttt_core::halo::fof::{FofParams, LinkingLength};
    use ttt_core::halo::unbind::UnbindParams;
    use ttt_core::halo::{HaloParams, SizeCut, find_haloes};
    use ttt_core::torque::protohalo::phase_space_offsets;
    use ttt_core::torque::tensors::fit_symmetric_deformation;
    use ttt_core::torque::tophat::{
        DisplacementField, TophatEvaluation, Window, symmetric_eigenvalues,
    };

    let dir = std::env::var("TTT_STOPPING_RUN").expect("TTT_STOPPING_RUN");
    let doc_path = std::env::var("TTT_STOPPING_DOC").expect("TTT_STOPPING_DOC");
    let doc: AnalysisResult =
        serde_json::from_str(&std::fs::read_to_string(doc_path).unwrap()).unwrap();
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{dir}/manifest.json")).unwrap())
            .unwrap();
    let softening = manifest["softening_mpc_h"].as_f64().unwrap();
    let load = |name: &str| read_snapshot(&format!("{dir}/{name}"));
    let ic = load("snapshot_000");
    let sel = load("snapshot_005");
    let cosmo = ttt_core::cosmology::Cosmology::einstein_de_sitter(ic.h);
    let (a_ic, box_size) = (ic.scale_factor, ic.box_mpc_h);
    let d_ic = cosmo.growth(a_ic);
    let vel_per_disp = a_ic * cosmo.hubble(a_ic) * cosmo.growth_rate(a_ic);
    let spec = JobSpec::default();
    let params = HaloParams {
        fof: FofParams::new(
            LinkingLength::Relative(spec.haloes.linking_length),
            spec.haloes.min_group,
        )
        .unwrap(),
        unbind: Some(UnbindParams {
            hubble_flow: spec.haloes.hubble_flow,
            ..UnbindParams::new(softening)
        }),
        cut: SizeCut {
            min_exclusive: spec.haloes.min_particles,
            max_inclusive: spec.haloes.max_particles,
        },
    };
    let cat = find_haloes(&sel, &cosmo, &params, &NoProgress).unwrap();
    drop(sel);
    assert_eq!(cat.haloes.len(), doc.haloes.len(), "the document's haloes");
    for (h, r) in cat.haloes.iter().zip(&doc.haloes) {
        assert_eq!((h.id, h.n_bound), (r.id, r.n_bound));
    }
    let lattice = ic.lattice().unwrap();
    let conv = lattice.convention;
    assert!(!conv.half_cell);
    let n = conv.n_side as usize;
    let index = ttt_core::snapshot::ids::IdIndex::new(&ic.ids).unwrap();
    let site_of = |id: u64| {
        let g = conv.grid_index(id).unwrap();
        (g[0] as usize * n + g[1] as usize) * n + g[2] as usize
    };
    let mut disp = vec![[0.0; 3]; n * n * n];
    for (p, &id) in ic.ids.iter().enumerate() {
        let q = conv.lagrangian_position(id, box_size);
        disp[site_of(id)] =
            [0, 1, 2].map(|d| ttt_core::periodic::min_image(ic.pos[p][d] - q[d], box_size));
    }
    let field = DisplacementField::new(&disp, n, box_size);
    drop(disp);

    // (δ0, λ1) from a displacement gradient ∂S_i/∂q_j at the IC time.
    let from_gradient = |g: &[[f64; 3]; 3]| {
        let minus = g.map(|row| row.map(|v| -v));
        let trace = g[0][0] + g[1][1] + g[2][2];
        (-trace / d_ic, symmetric_eigenvalues(&minus)[0] / d_ic)
    };
    let mut candidates: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let baseline: Vec<(f64, f64)> = doc
        .haloes
        .iter()
        .map(|r| (r.delta0.unwrap(), r.lambda1.unwrap()))
        .collect();
    // The document's own values, checked on a few haloes by the exact sum.
    for r in doc.haloes.iter().step_by(doc.haloes.len() / 8 + 1) {
        let g = field
            .smoothed_at_with(&r.q_bar, r.tophat_radius, false)
            .gradient;
        let (d, l) = from_gradient(&g);
        assert!(
            (d - r.delta0.unwrap()).abs() < 1e-3 * d.abs().max(0.1),
            "{d} {r:?}"
        );
        assert!((l - r.lambda1.unwrap()).abs() < 1e-3 * l.abs().max(0.1));
    }
    candidates.push((
        "top-hat, bound mass, at q̄ (default)".into(),
        baseline.clone(),
    ));
    candidates.push((
        "the same × 3/5 (growing mode of a Hubble-flow start)".into(),
        baseline.iter().map(|(d, l)| (0.6 * d, 0.6 * l)).collect(),
    ));
    let smoothed = |name: &str, window: Window, point: &dyn Fn(usize) -> ([f64; 3], f64)| {
        let t = std::time::Instant::now();
        let points: Vec<_> = (0..doc.haloes.len()).map(point).collect();
        let out = field
            .smoothed_many_window(&points, window, TophatEvaluation::Grid, false, &NoProgress)
            .unwrap();
        eprintln!("{name}: {:.0} s", t.elapsed().as_secs_f64());
        (
            name.to_string(),
            out.iter().map(|s| from_gradient(&s.gradient)).collect(),
        )
    };
    let h = &doc.haloes;
    candidates.push(smoothed(
        "top-hat, FoF mass, at q̄",
        Window::TopHat,
        &|i| {
            let r = &h[i];
            (
                r.q_bar,
                r.tophat_radius * (r.n_fof as f64 / r.n_bound as f64).cbrt(),
            )
        },
    ));
    candidates.push(smoothed(
        "top-hat, bound mass, at the IC centre of mass x̄(z_ic)",
        Window::TopHat,
        &|i| {
            (
                h[i].x[&doc.snapshots.iter().find(|s| s.role == "ic").unwrap().label],
                h[i].tophat_radius,
            )
        },
    ));
    candidates.push(smoothed(
        "Gaussian of the same mass (0.643 R), at q̄",
        Window::Gaussian,
        &|i| {
            (
                h[i].q_bar,
                Window::Gaussian.radius_of_equal_mass(h[i].tophat_radius),
            )
        },
    ));
    candidates.push(smoothed(
        "Gaussian of dispersion R, at q̄",
        Window::Gaussian,
        &|i| (h[i].q_bar, h[i].tophat_radius),
    ));

    // The proto-halo's own particles: the mean unsmoothed strain over its lattice sites, and
    // the fitted deformation tensor of eq. 13 (v = 𝒟 x′, v = aHf S in the growing mode).
    let members: Vec<Vec<usize>> = cat
        .haloes
        .iter()
        .map(|h| index.indices_of(&h.members, "ICs").unwrap())
        .collect();
    // ∂S_i/∂q_j at every lattice site (i k_j S_i(k), Nyquist zeroed), one component at a time,
    // summed over each proto-halo's sites.
    let fft = ttt_core::field::Fft3::new(n);
    let kf = 2.0 * std::f64::consts::PI / box_size;
    let sites: Vec<Vec<usize>> = cat
        .haloes
        .iter()
        .map(|h| h.members.iter().map(|&id| site_of(id)).collect())
        .collect();
    let mut mean_strain = vec![[[0.0f64; 3]; 3]; sites.len()];
    for i in 0..3 {
        for j in i..3 {
            let mut c = field.full_modes(i);
            for (idx, v) in c.iter_mut().enumerate() {
                let g = [idx / (n * n), (idx / n) % n, idx % n];
                let k = kf * fft.derivative_factor(g[j]);
                *v *= rustfft::num_complex::Complex64::new(0.0, k);
            }
            fft.inverse(&mut c);
            let scale = 1.0 / (n * n * n) as f64;
            for (m, s) in mean_strain.iter_mut().zip(&sites) {
                let v = s.iter().map(|&k| c[k].re).sum::<f64>() * scale / s.len() as f64;
                m[i][j] = v;
                m[j][i] = v;
            }
        }
    }
    candidates.push((
        "mean unsmoothed strain over the proto-halo's own sites".into(),
        mean_strain.iter().map(from_gradient).collect(),
    ));
    let fitted: Vec<(f64, f64)> = members
        .iter()
        .map(|idx| {
            let mass: Vec<f64> = idx.iter().map(|&i| ic.particle_mass(i)).collect();
            let pos: Vec<[f64; 3]> = idx.iter().map(|&i| ic.pos[i]).collect();
            let vel: Vec<[f64; 3]> = idx.iter().map(|&i| ic.vel[i]).collect();
            let (x_rel, v_rel) = phase_space_offsets(&pos, &vel, &mass, box_size);
            let d = fit_symmetric_deformation(&x_rel, &v_rel, &mass).unwrap();
            from_gradient(&d.map(|row| row.map(|v| v / vel_per_disp)))
        })
        .collect();
    candidates.push((
        "fitted deformation tensor of the particles (eq. 13)".into(),
        fitted,
    ));

    // Calibration in Einstein–de Sitter: the spin grows as t until min(f t_x, t_sel).
    let t_ic = a_ic.powf(1.5);
    let amp: Vec<f64> = h
        .iter()
        .map(|r| norm(r.l_model["tophat"]) / norm(r.l_true["z0"]))
        .collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        ttt_core::stats::percentile(&v, 50.0)
    };
    let calibrate = |t_x: &[Option<f64>]| {
        let m = |f: f64| {
            median(
                amp.iter()
                    .zip(t_x)
                    .map(|(a, t)| a * t.map_or(1.0, |t| (f * t).min(1.0)) / t_ic)
                    .collect(),
            ) - 1.0
        };
        let (mut lo, mut hi) = (1e-4f64.ln(), 1e4f64.ln());
        if !(m(lo.exp()) <= 0.0 && m(hi.exp()) >= 0.0) {
            return f64::NAN;
        }
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if m(mid.exp()) < 0.0 {
                lo = mid
            } else {
                hi = mid
            }
        }
        hi.exp()
    };
    let pct = |v: &[f64]| {
        let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        [15.9, 50.0, 84.1].map(|p| ttt_core::stats::percentile(&v, p))
    };
    let fixed = calibrate(&vec![Some(1.0); h.len()]);
    println!(
        "{} haloes; fixed rule: f = {fixed:.3} t0 (paper 0.35); document: {:?}",
        h.len(),
        doc.stopping
            .iter()
            .filter(|s| s.method == "tophat")
            .map(|s| (s.rule.clone(), s.fraction))
            .collect::<Vec<_>>()
    );
    println!(
        "| definition | δ0 p15.9 / p50 / p84.1 | λ1 p15.9 / p50 / p84.1 | median t_ta/t0 | f(t_ta) | f(t_1D) |"
    );
    println!("|---|---|---|---|---|---|");
    for (name, values) in &candidates {
        let t_ta: Vec<Option<f64>> = values
            .iter()
            .map(|(d, _)| {
                (*d > 0.0).then(|| (ttt_core::cosmology::DELTA_TURNAROUND_EDS / d).powf(1.5))
            })
            .collect();
        let t_1d: Vec<Option<f64>> = values
            .iter()
            .map(|(_, l)| (*l > 0.0).then(|| l.powf(-1.5)))
            .collect();
        let d = pct(&values.iter().map(|v| v.0).collect::<Vec<_>>());
        let l = pct(&values.iter().map(|v| v.1).collect::<Vec<_>>());
        let tta = median(t_ta.iter().map(|t| t.unwrap_or(f64::INFINITY)).collect());
        println!(
            "| {name} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {tta:.2} | {:.2} | {:.2} |",
            d[0],
            d[1],
            d[2],
            l[0],
            l[1],
            l[2],
            calibrate(&t_ta),
            calibrate(&t_1d)
        );
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

#[test]
fn the_collapse_window_and_mass_set_delta0_and_lambda1_and_nothing_else() {
    use ttt_core::analysis::spec::{CollapseMass, CollapseSpec, CollapseWindow};
    use ttt_core::torque::tophat::{DisplacementField, Window, symmetric_eigenvalues};
    let snaps = fixture();
    let base = analyse(&snaps, &reference_spec());
    let mut spec = reference_spec();
    spec.collapse = CollapseSpec {
        window: CollapseWindow::Gaussian,
        mass: CollapseMass::Fof,
    };
    let other = analyse(&snaps, &spec);
    // The exact Gaussian sum at q̄, of dispersion R_G for the FoF group's mass.
    let ic = &snaps[0].snapshot;
    let lattice = ic.lattice().unwrap();
    let n = lattice.convention.n_side as usize;
    let mut disp = vec![[0.0; 3]; n * n * n];
    for (p, &id) in ic.ids.iter().enumerate() {
        let g = lattice.convention.grid_index(id).unwrap();
        let q = lattice.lagrangian_position(id, ic.box_mpc_h);
        disp[(g[0] as usize * n + g[1] as usize) * n + g[2] as usize] =
            [0, 1, 2].map(|d| ttt_core::periodic::min_image(ic.pos[p][d] - q[d], ic.box_mpc_h));
    }
    let field = DisplacementField::new(&disp, n, ic.box_mpc_h);
    let d_ic = ic.scale_factor;
    let mut moved = 0;
    for (a, b) in base.haloes.iter().zip(&other.haloes) {
        assert_eq!(
            (a.id, &a.l_model, &a.ratio_ic),
            (b.id, &b.l_model, &b.ratio_ic)
        );
        let r = a.tophat_radius * (a.n_fof as f64 / a.n_bound as f64).cbrt();
        let rg = Window::Gaussian.radius_of_equal_mass(r);
        let g = field
            .smoothed_at_window(&a.q_bar, rg, Window::Gaussian, false)
            .gradient;
        let delta0 = -(g[0][0] + g[1][1] + g[2][2]) / d_ic;
        let lambda1 = symmetric_eigenvalues(&g.map(|row| row.map(|v| -v)))[0] / d_ic;
        let (d, l) = (b.delta0.unwrap(), b.lambda1.unwrap());
        assert!((d - delta0).abs() < 1e-10 * delta0.abs(), "{d} {delta0}");
        assert!((l - lambda1).abs() < 1e-10 * lambda1.abs(), "{l} {lambda1}");
        // EdS: t_ta/t0 = (1.686 · 0.63 / δ0)^1.5, t_1D/t0 = λ1^−1.5.
        let t_ta = (ttt_core::cosmology::DELTA_TURNAROUND_EDS / d).powf(1.5);
        assert!((b.t_ta_over_t0.unwrap() - t_ta).abs() < 1e-9 * t_ta);
        assert!((b.t_1d_over_t0.unwrap() - l.powf(-1.5)).abs() < 1e-9 * l.powf(-1.5));
        moved += usize::from(d < a.delta0.unwrap());
    }
    // A Gaussian of the same mass smooths more than the top-hat: δ0 drops for most haloes.
    assert!(moved * 4 > 3 * base.haloes.len(), "{moved}");
    // The stopping rows move with t_x; the IC rows and the fixed rule do not.
    let row = |doc: &AnalysisResult, stopping: &str| {
        doc.tables
            .amplitude
            .iter()
            .find(|r| {
                let k = &r.key;
                k.method == "tophat" && k.z == 0.0 && k.stopping == stopping
            })
            .cloned()
            .unwrap()
    };
    assert_eq!(row(&base, "t0"), row(&other, "t0"));
    assert_ne!(row(&base, "t_ta").summary, row(&other, "t_ta").summary);
    assert_eq!(base.tables.angle, other.tables.angle);
}
