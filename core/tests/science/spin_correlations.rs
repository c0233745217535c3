//! §§7–8 in the pipeline, on the real GADGET-4 run: the correlation variants are the pairs of
//! the per-halo records (recounted here by brute force), a further selection reproduces the main
//! one when given the same cut, the measured IC spectrum is the run's own input spectrum, and the
//! document's model and amplitude fields hang together.

// Vector components are indexed alongside each other.
#![allow(clippy::needless_range_loop)]

use ttt_core::analysis::document::{AnalysisResult, CorrelationSet, HaloRecord};
use ttt_core::analysis::spec::{JobSpec, SelectionSpec, SpectrumSpec, TophatEvaluationSpec};
use ttt_core::analysis::{LabelledSnapshot, RunContext, run};
use ttt_core::progress::NoProgress;
use ttt_core::spectrum::{PowerSpectrum, Transfer};

use crate::common::labelled;

/// The IC, z = 1.2 and z = 0 snapshots of the run.
fn fixture() -> Vec<LabelledSnapshot> {
    labelled(&[
        ("z50", "snapshot_000"),
        ("z1.2", "snapshot_002"),
        ("z0", "snapshot_005"),
    ])
}

/// The run's own spectrum (its parameter file: EBW, Γ = 0.21, σ8 = 0.51).
fn run_spectrum() -> SpectrumSpec {
    SpectrumSpec {
        transfer: Transfer::Ebw,
        gamma: 0.21,
        n: 1.0,
        sigma8: 0.51,
    }
}

fn spec() -> JobSpec {
    let mut spec = JobSpec::default();
    spec.haloes.softening = Some(0.011);
    spec.tophat.evaluation = TophatEvaluationSpec::Exact;
    let c = spec.correlations.as_mut().unwrap();
    c.spectrum = Some(run_spectrum());
    c.bins.r_min = 0.5;
    c.bins.r_max = 15.0;
    c.bins.count = 6;
    c.errors = ttt_core::correlation::ErrorEstimate::Jackknife { side: 2 };
    spec
}

fn analyse(snaps: &[LabelledSnapshot], spec: &JobSpec) -> AnalysisResult {
    run(snaps, spec, &RunContext::default(), &NoProgress).unwrap()
}

/// η and η₂ by brute force over all pairs, with the minimum image.
fn brute_force(
    pos: &[[f64; 3]],
    spins: &[[f64; 3]],
    box_size: f64,
    edges: (f64, f64),
) -> (u64, f64, f64) {
    let unit = |v: &[f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|c| c / n)
    };
    let (mut n, mut s1, mut s2) = (0u64, 0.0, 0.0);
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            let mut d2 = 0.0;
            for d in 0..3 {
                let mut x = (pos[j][d] - pos[i][d]).rem_euclid(box_size);
                if x > 0.5 * box_size {
                    x -= box_size;
                }
                d2 += x * x;
            }
            let r = f64::sqrt(d2);
            if r >= edges.0 && r < edges.1 {
                let (a, b) = (unit(&spins[i]), unit(&spins[j]));
                let c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
                n += 1;
                s1 += c;
                s2 += c * c;
            }
        }
    }
    (n, s1, s2)
}

fn variant_inputs(
    set: &CorrelationSet,
    haloes: &[HaloRecord],
    name: &str,
) -> Vec<([f64; 3], [f64; 3])> {
    let sel = set.selection.as_str();
    haloes
        .iter()
        .filter_map(|h| {
            Some(match name {
                "true_ic" => (h.x["z50"], h.l_true["z50"]),
                "true_select" => (h.x[sel], h.l_true[sel]),
                "ttt_lagrangian" => (h.q_bar, *h.l_model.get("tophat")?),
                "ttt_select" => (h.x[sel], *h.l_model.get("tophat")?),
                _ => unreachable!(),
            })
        })
        .collect()
}

#[test]
fn the_variants_are_the_pairs_of_the_halo_records() {
    let snaps = fixture();
    let result = analyse(&snaps, &spec());
    let c = result.correlations.as_ref().unwrap();
    assert_eq!(c.ttt_method, "tophat");
    assert_eq!(c.sets.len(), 1);
    let set = &c.sets[0];
    assert_eq!(set.figure, "11");
    assert_eq!(set.selection, "z0");
    assert_eq!(set.haloes, result.haloes.len());
    let names: Vec<&str> = set.variants.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(
        names,
        ["true_ic", "true_select", "ttt_lagrangian", "ttt_select"]
    );
    let box_size = snaps[0].snapshot.box_mpc_h;
    let mut pairs = 0;
    for v in &set.variants {
        let (pos, spins): (Vec<[f64; 3]>, Vec<[f64; 3]>) =
            variant_inputs(set, &result.haloes, &v.name)
                .into_iter()
                .unzip();
        assert_eq!(v.haloes, pos.len());
        for b in &v.bins {
            let (n, s1, s2) = brute_force(&pos, &spins, box_size, (b.r_min, b.r_max));
            assert_eq!(b.pairs, n, "{} r = {}", v.name, b.r);
            pairs += n;
            if n > 0 {
                let (eta, eta2) = (s1 / n as f64, s2 / n as f64 - 1.0 / 3.0);
                assert!((b.eta.unwrap() - eta).abs() < 1e-12, "{}", v.name);
                assert!((b.eta2.unwrap() - eta2).abs() < 1e-12, "{}", v.name);
                // A bin a single jackknife deletion empties has no error.
                assert_eq!(b.eta_error.is_some(), b.eta2_error.is_some());
                assert!(b.eta_error.is_none_or(|e| e >= 0.0));
                if n >= 10 {
                    assert!(b.eta_error.unwrap() > 0.0, "{} r = {}", v.name, b.r);
                }
            } else {
                assert!(b.eta.is_none() && b.eta2.is_none());
            }
        }
    }
    assert!(pairs > 50, "only {pairs} pairs in all bins");

    // The models: both sources, the CP and LP fits for every variant in the bin of r = 3.
    assert_eq!(c.spectrum.analytic_source.as_deref(), Some("spec"));
    let sources: Vec<&str> = set.models.iter().map(|m| m.source.as_str()).collect();
    assert_eq!(sources, ["analytic", "measured"]);
    let fit_bin = set.variants[0]
        .bins
        .iter()
        .position(|b| b.r_min <= 3.0 && 3.0 < b.r_max)
        .unwrap();
    for m in &set.models {
        assert_eq!(m.at_bins.len(), 6);
        assert_eq!(m.fits.len(), 12);
        assert!(m.sigma_m > 0.0 && m.sigma_m.is_finite());
        for f in &m.fits {
            let v = set.variants.iter().find(|v| v.name == f.variant).unwrap();
            assert_eq!(f.eta2, v.bins[fit_bin].eta2);
            let shape = match f.model.as_str() {
                "catelan_porciani" => m.at_bins[fit_bin].catelan_porciani,
                "catelan_porciani_printed" => m.at_bins[fit_bin].catelan_porciani_printed,
                "lee_pen" => m.at_bins[fit_bin].lee_pen,
                other => panic!("{other}"),
            };
            if let Some(a) = f.amplitude.a {
                let eta2 = f.eta2.unwrap();
                assert!((a * a * shape - eta2).abs() < 1e-12 * eta2.abs().max(1.0));
            }
        }
    }
    // The smoothing is the smallest halo's mass.
    let smallest = result
        .haloes
        .iter()
        .map(|h| h.mass)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(set.smoothing_mass, smallest);
    // Direct a: three kinds of spin by three shear methods.
    assert_eq!(set.direct.len(), 9);
    for d in &set.direct {
        let a = d.amplitude.unwrap();
        assert_eq!(a.haloes, result.haloes.len(), "{} {}", d.spins, d.shear);
        assert!(a.a.is_finite() && a.error > 0.0);
    }
}

#[test]
fn a_further_selection_with_the_same_cut_is_the_main_one() {
    let snaps = fixture();
    let mut spec = spec();
    let c = spec.correlations.as_mut().unwrap();
    c.selections = vec![
        SelectionSpec {
            snapshot: "z0".into(),
            min_particles: 100,
            max_particles: Some(3000),
        },
        SelectionSpec {
            snapshot: "z1.2".into(),
            min_particles: 9,
            max_particles: None,
        },
    ];
    let result = analyse(&snaps, &spec);
    let sets = &result.correlations.as_ref().unwrap().sets;
    assert_eq!(sets.len(), 3);
    let (main, same, early) = (&sets[0], &sets[1], &sets[2]);
    assert_eq!(same.figure, "12");
    assert_eq!(same.haloes, main.haloes);
    assert_eq!(same.variants, main.variants);
    assert_eq!(same.smoothing_mass, main.smoothing_mass);
    // Only the TTT method's shear for a further selection.
    let shears: Vec<&str> = same.direct.iter().map(|d| d.shear.as_str()).collect();
    assert_eq!(shears, ["tophat"; 3]);
    for (d, m) in same
        .direct
        .iter()
        .zip(main.direct.iter().filter(|d| d.shear == "tophat"))
    {
        assert_eq!(d, m);
    }
    // Haloes of more than 9 particles at z = 1.2 are more numerous and smaller.
    assert_eq!(early.selection, "z1.2");
    assert!(
        early.haloes > main.haloes,
        "{} vs {}",
        early.haloes,
        main.haloes
    );
    assert!(early.smoothing_mass < main.smoothing_mass);
    let m = snaps[0].snapshot.particle_mass(0);
    assert!(early.smoothing_mass > 9.0 * m && early.smoothing_mass < 20.0 * m);
}

#[test]
fn the_measured_ic_spectrum_is_the_runs_input_spectrum() {
    // GADGET-4 laid its ICs with the EBW spectrum of Γ = 0.21 and σ8 = 0.51; the δ = −∇·S of
    // its displacements, grown to z = 0, must scatter around it as Rayleigh amplitudes do.
    let snaps = fixture();
    let result = analyse(&snaps, &spec());
    let report = &result.correlations.as_ref().unwrap().spectrum;
    assert_eq!(report.grid, 32);
    let ps = PowerSpectrum::normalized(Transfer::Ebw, 0.21, 1.0, 0.51).unwrap();
    assert_eq!(report.analytic, Some(ps));
    let k_nyquist = std::f64::consts::PI * 32.0 / snaps[0].snapshot.box_mpc_h;
    // |δ_k|² of each independent mode (half of the wave vectors) is exponential, so a bin's
    // measured/analytic has variance 2/modes: weight it by modes/2.
    let (mut chi2, mut dof, mut sum_w, mut sum_wr) = (0.0, 0, 0.0, 0.0);
    for b in &report.bins {
        assert_eq!(b.analytic, Some(ps.power(b.k)));
        if b.k > 0.5 * k_nyquist {
            continue;
        }
        let (ratio, weight) = (b.measured / b.analytic.unwrap(), 0.5 * b.modes as f64);
        chi2 += weight * (ratio - 1.0).powi(2);
        (sum_w, sum_wr) = (sum_w + weight, sum_wr + weight * ratio);
        dof += 1;
    }
    assert!(dof >= 5, "{dof} bins");
    // The amplitude is measured to σ_A = 1/√Σw: P(k) 10 % off would be more than 3σ_A away.
    let (amplitude, sigma_a) = (sum_wr / sum_w, sum_w.sqrt().recip());
    assert!(3.0 * sigma_a < 0.1, "σ_A = {sigma_a}");
    assert!(
        (amplitude - 1.0).abs() < 3.0 * sigma_a,
        "measured/analytic = {amplitude} ± {sigma_a}"
    );
    // The shape: χ² within 3σ of its expectation dof (variance 2·dof).
    let bound = dof as f64 + 3.0 * (2.0 * dof as f64).sqrt();
    assert!(chi2 < bound, "χ² = {chi2} for {dof} bins (bound {bound})");
    eprintln!("measured/analytic = {amplitude} ± {sigma_a}, χ² = {chi2} for {dof} bins");
}

#[test]
fn the_metadata_spectrum_is_used_when_the_spec_has_none() {
    let mut spec = spec();
    spec.correlations.as_mut().unwrap().spectrum = None;
    let snaps = fixture();
    let bare = analyse(&snaps, &spec);
    let c = bare.correlations.as_ref().unwrap();
    assert_eq!(c.spectrum.analytic, None);
    let sources: Vec<&str> = c.sets[0].models.iter().map(|m| m.source.as_str()).collect();
    assert_eq!(sources, ["measured"]);
    let context = RunContext {
        spectrum: Some(PowerSpectrum::tau_cdm()),
        ..RunContext::default()
    };
    let with = run(&snaps, &spec, &context, &NoProgress).unwrap();
    let c = with.correlations.as_ref().unwrap();
    assert_eq!(c.spectrum.analytic_source.as_deref(), Some("metadata"));
    assert_eq!(c.sets[0].models.len(), 2);
}

#[test]
fn correlations_can_be_skipped_and_bad_selections_are_named() {
    let snaps = fixture();
    let mut spec = spec();
    spec.correlations = None;
    assert!(analyse(&snaps, &spec).correlations.is_none());

    let mut spec = self::spec();
    spec.correlations.as_mut().unwrap().selections = vec![SelectionSpec {
        snapshot: "z7".into(),
        min_particles: 9,
        max_particles: None,
    }];
    let err = run(&snaps, &spec, &RunContext::default(), &NoProgress)
        .unwrap_err()
        .to_string();
    assert!(err.contains("correlations.selections[0].snapshot"), "{err}");
    assert!(err.contains("z7"), "{err}");

    // A cut no halo passes is a warning, not an error.
    spec.correlations.as_mut().unwrap().selections = vec![SelectionSpec {
        snapshot: "z50".into(),
        min_particles: 9,
        max_particles: None,
    }];
    let result = analyse(&snaps, &spec);
    assert_eq!(result.correlations.as_ref().unwrap().sets.len(), 1);
    assert!(
        result.warnings.iter().any(|w| w.contains("selections[0]")),
        "{:?}",
        result.warnings
    );
}
