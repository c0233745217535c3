//! Spin–spin correlations: isotropic spins give η = η₂ = 0 within the quoted errors (the
//! jackknife calibrated, the bootstrap √3 too wide as the module docs derive), the cell list
//! finds exactly the pairs and sums of a brute-force count, and the result depends neither on
//! the order of the haloes, nor on the box origin, nor on the number of threads.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use ttt_core::correlation::{Bins, CorrelationBin, ErrorEstimate, spin_correlation};
use ttt_core::periodic::min_image;

fn random_haloes(seed: u64, n: usize, box_size: f64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pos = (0..n)
        .map(|_| [0; 3].map(|_| rng.random::<f64>() * box_size))
        .collect();
    let spins = (0..n)
        .map(|_| [0; 3].map(|_| StandardNormal.sample(&mut rng)))
        .collect();
    (pos, spins)
}

const BOOTSTRAP: ErrorEstimate = ErrorEstimate::Bootstrap {
    samples: 100,
    seed: 11,
};

/// Over 40 catalogues of isotropic spins, after checking that no (η, η₂) is beyond 5 quoted
/// sigmas of zero: each value, its quoted σ, and its true σ, √(1/3) and √(4/45) over the root
/// of the pair count (the pairs' c = L̂·L̂′ are uncorrelated, with variance 1/3, and c² has
/// variance 1/5 − 1/9).
fn isotropic_values(errors: impl Fn(u64) -> ErrorEstimate) -> Vec<(f64, f64, f64)> {
    let bins = Bins::log(1.0, 12.0, 5).unwrap();
    let mut out = Vec::new();
    for seed in 0..40 {
        let (pos, spins) = random_haloes(seed, 1500, 60.0);
        for b in spin_correlation(&pos, &spins, 60.0, &bins, &errors(seed)) {
            let n = b.pairs as f64;
            for (v, e, var) in [
                (b.eta, b.eta_error, 1.0 / 3.0),
                (b.eta2, b.eta2_error, 4.0 / 45.0),
            ] {
                let (v, e) = (v.unwrap(), e.unwrap());
                assert!(v.abs() < 5.0 * e, "{v} ± {e} in bin {:.2}", b.r);
                out.push((v, e, (var / n).sqrt()));
            }
        }
    }
    out
}

fn fraction_within(values: &[(f64, f64, f64)], k: f64) -> f64 {
    let within = values.iter().filter(|(v, e, _)| v.abs() < k * e).count();
    within as f64 / values.len() as f64
}

fn mean_error_ratio(values: &[(f64, f64, f64)]) -> f64 {
    values.iter().map(|(_, e, truth)| e / truth).sum::<f64>() / values.len() as f64
}

#[test]
fn isotropic_spins_are_uncorrelated_within_calibrated_jackknife_errors() {
    let values = isotropic_values(|_| ErrorEstimate::Jackknife { side: 3 });
    let fraction = fraction_within(&values, 1.0);
    // 400 values: the binomial one-sigma spread of 68 % is 2.3 %; measured 0.72.
    assert!(
        (0.58..0.80).contains(&fraction),
        "{fraction} of bins within 1σ"
    );
    // Measured 1.14: a little wide, as the fraction says.
    let ratio = mean_error_ratio(&values);
    assert!((0.95..1.3).contains(&ratio), "σ is {ratio} of the truth");
}

#[test]
fn isotropic_spins_are_uncorrelated_within_bootstrap_errors_root_three_too_wide() {
    let values = isotropic_values(|seed| ErrorEstimate::Bootstrap {
        samples: 100,
        seed: 1000 + seed,
    });
    // The bootstrap σ is √3 times the true one for uncorrelated pairs: P(|Z| < √3) = 0.917 of
    // the values fall within it, and P(|Z| < 1) = 0.683 within σ/√3 (binomial spreads 1.4 %
    // and 2.3 %, plus the bootstrap's own noise).
    // Measured 1.72, 0.90 and 0.65.
    let ratio = mean_error_ratio(&values);
    assert!((1.6..1.85).contains(&ratio), "σ is {ratio} of the truth");
    let wide = fraction_within(&values, 1.0);
    assert!((0.87..0.96).contains(&wide), "{wide} of bins within 1σ");
    let narrowed = fraction_within(&values, 1.0 / 3f64.sqrt());
    assert!(
        (0.61..0.76).contains(&narrowed),
        "{narrowed} of bins within σ/√3"
    );
}

fn same_bits(a: &[CorrelationBin], b: &[CorrelationBin]) -> bool {
    let bits = |r: &[CorrelationBin]| -> Vec<u64> {
        r.iter()
            .flat_map(|b| {
                let o = |x: Option<f64>| x.map_or(u64::MAX, f64::to_bits);
                [
                    b.pairs,
                    o(b.eta),
                    o(b.eta_error),
                    o(b.eta2),
                    o(b.eta2_error),
                ]
            })
            .collect()
    };
    bits(a) == bits(b)
}

#[test]
fn the_order_of_the_haloes_does_not_matter() {
    let (pos, spins) = random_haloes(21, 3000, 60.0);
    let mut order: Vec<usize> = (0..pos.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(4));
    let (pos2, spins2): (Vec<_>, Vec<_>) = order.iter().map(|&i| (pos[i], spins[i])).unzip();
    let bins = Bins::log(0.5, 10.0, 5).unwrap();
    for errors in [ErrorEstimate::default(), BOOTSTRAP] {
        let a = spin_correlation(&pos, &spins, 60.0, &bins, &errors);
        let b = spin_correlation(&pos2, &spins2, 60.0, &bins, &errors);
        // The haloes are put in a canonical order first, so not a bit changes.
        assert!(same_bits(&a, &b), "{errors:?}");
    }
}

fn assert_close(a: &[CorrelationBin], b: &[CorrelationBin], errors: bool) {
    let close = |x: Option<f64>, y: Option<f64>| (x.unwrap() - y.unwrap()).abs() < 1e-12;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.pairs, y.pairs);
        assert!(
            close(x.eta, y.eta) && close(x.eta2, y.eta2),
            "{x:?} vs {y:?}"
        );
        if errors {
            let e = |x: Option<f64>, y: Option<f64>| close(x, y) && x.unwrap() > 1e-5;
            assert!(e(x.eta_error, y.eta_error), "{x:?} vs {y:?}");
            assert!(e(x.eta2_error, y.eta2_error), "{x:?} vs {y:?}");
        }
    }
}

#[test]
fn a_translation_across_the_boundary_does_not_matter() {
    let l = 60.0;
    let (pos, spins) = random_haloes(22, 3000, l);
    let shifted = |t: [f64; 3]| -> Vec<[f64; 3]> {
        pos.iter()
            .map(|p| [p[0] + t[0], p[1] + t[1], p[2] + t[2]])
            .collect()
    };
    let bins = Bins::log(0.5, 10.0, 5).unwrap();
    let run = |p: &[[f64; 3]], e| spin_correlation(p, &spins, l, &bins, &e);
    // Any shift keeps every pair and the bootstrap draws (they follow the spins).
    let any = shifted([0.37 * l, -0.81 * l, 1.53 * l]);
    assert_close(&run(&pos, BOOTSTRAP), &run(&any, BOOTSTRAP), true);
    let jackknife = ErrorEstimate::Jackknife { side: 3 };
    assert_close(&run(&pos, jackknife), &run(&any, jackknife), false);
    // A shift by whole sub-volumes keeps the jackknife errors too.
    let aligned = shifted([l / 3.0, -2.0 * l / 3.0, 4.0 * l / 3.0]);
    assert_close(&run(&pos, jackknife), &run(&aligned, jackknife), true);
    // But a shift is not nothing: the sub-volumes move with the box, not the haloes.
    let moved = run(&any, jackknife);
    let base = run(&pos, jackknife);
    assert!(
        moved
            .iter()
            .zip(&base)
            .any(|(x, y)| (x.eta_error.unwrap() - y.eta_error.unwrap()).abs() > 1e-6)
    );
}

#[test]
fn one_and_two_threads_give_the_same_bits() {
    // 16 leaves of the pair pass.
    let (pos, spins) = random_haloes(23, 4000, 60.0);
    let bins = Bins::log(0.5, 10.0, 8).unwrap();
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let (one, two) = (pool(1), pool(2));
    for errors in [ErrorEstimate::default(), BOOTSTRAP] {
        let run = || spin_correlation(&pos, &spins, 60.0, &bins, &errors);
        let (a, b) = (one.install(run), two.install(run));
        assert!(same_bits(&a, &b), "{errors:?}");
    }
}

/// Pair counts and Σ L̂·L̂′ per bin by visiting every pair.
fn brute_force(
    pos: &[[f64; 3]],
    spins: &[[f64; 3]],
    box_size: f64,
    edges: &[f64],
) -> Vec<(u64, f64)> {
    let unit = |s: &[f64; 3]| {
        let n = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
        s.map(|c| c / n)
    };
    let mut out = vec![(0u64, 0.0); edges.len() - 1];
    for i in 0..pos.len() {
        for j in i + 1..pos.len() {
            let d: f64 = (0..3)
                .map(|c| min_image(pos[j][c] - pos[i][c], box_size).powi(2))
                .sum::<f64>()
                .sqrt();
            if let Some(k) = (0..edges.len() - 1).find(|&k| d >= edges[k] && d < edges[k + 1]) {
                let (a, b) = (unit(&spins[i]), unit(&spins[j]));
                out[k].0 += 1;
                out[k].1 += a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            }
        }
    }
    out
}

#[test]
fn the_pairs_and_sums_are_those_of_a_brute_force_count() {
    let box_size = 40.0;
    // Positions also outside the box, to be wrapped.
    let (mut pos, spins) = random_haloes(9, 1200, box_size);
    for p in pos.iter_mut().step_by(7) {
        p[1] -= 2.0 * box_size;
    }
    // r_max 8 gives a cell list of 5 cells a side, r_max 16 all pairs.
    for r_max in [8.0, 16.0] {
        let bins = Bins::log(0.5, r_max, 5).unwrap();
        let fast = spin_correlation(&pos, &spins, box_size, &bins, &ErrorEstimate::default());
        let slow = brute_force(&pos, &spins, box_size, bins.edges());
        for (k, (b, &(n, dot))) in fast.iter().zip(&slow).enumerate() {
            assert_eq!(b.pairs, n, "bin {k}");
            let sum = b.eta.unwrap() * n as f64;
            assert!((sum - dot).abs() < 1e-9, "bin {k}: {sum} vs {dot}");
        }
    }
}
