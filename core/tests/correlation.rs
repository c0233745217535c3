//! Spin–spin correlations: isotropic spins give η = η₂ = 0 within the quoted errors, with the
//! errors calibrated (about 68 % of bins within one sigma), and the cell list finds exactly the
//! pairs of a brute-force count.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use ttt_core::correlation::{Bins, spin_correlation};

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

#[test]
fn isotropic_spins_are_uncorrelated_within_calibrated_errors() {
    let bins = Bins::log(1.0, 12.0, 5).unwrap();
    let (mut within, mut total) = (0usize, 0usize);
    for seed in 0..40 {
        let (pos, spins) = random_haloes(seed, 1500, 60.0);
        for b in spin_correlation(&pos, &spins, 60.0, &bins, 3) {
            for (v, e) in [(b.eta, b.eta_error), (b.eta2, b.eta2_error)] {
                let (v, e) = (v.unwrap(), e.unwrap());
                assert!(v.abs() < 5.0 * e, "{v} ± {e} in bin {:.2}", b.r);
                within += usize::from(v.abs() < e);
                total += 1;
            }
        }
    }
    let fraction = within as f64 / total as f64;
    // 400 bins: the binomial one-sigma spread of 68 % is 2.3 %; jackknife is a little wide.
    assert!(
        (0.58..0.80).contains(&fraction),
        "{fraction} of bins within 1σ"
    );
}

#[test]
fn the_cell_list_finds_the_brute_force_pairs() {
    let box_size = 40.0;
    let (pos, spins) = random_haloes(9, 600, box_size);
    let bins = Bins::log(0.5, 8.0, 4).unwrap();
    let fast = spin_correlation(&pos, &spins, box_size, &bins, 1);
    let edges = bins.edges();
    for (k, b) in fast.iter().enumerate() {
        let mut n = 0u64;
        for i in 0..pos.len() {
            for j in i + 1..pos.len() {
                let d: f64 = (0..3)
                    .map(|c| ttt_core::periodic::min_image(pos[j][c] - pos[i][c], box_size).powi(2))
                    .sum::<f64>()
                    .sqrt();
                n += u64::from(d >= edges[k] && d < edges[k + 1]);
            }
        }
        assert_eq!(b.pairs, n, "bin {k}");
    }
}
