//! Gaussian random fields and Zel'dovich initial conditions on a particle lattice.
//!
//! The white noise is drawn in real space, cell by cell in index order from one ChaCha8 stream,
//! so a seed fixes the realisation on every platform and thread count. Its transform is scaled
//! by √(P(k) N³/V) (see [`crate::field`] for the DFT convention): for unit-variance noise this
//! gives ⟨|δ_k|²⟩ = N⁶ P(k)/V, the discrete form of ⟨|δ̃(k)|²⟩ = V P(k).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use crate::field::{Fft3, frequency};

/// The linear density contrast of a Gaussian random field with power spectrum `power` (a
/// function of k in h/Mpc), in Fourier space on an `n³` grid of a box of side `box_size`
/// (Mpc/h), at the normalisation of `power` (z = 0 for the core's spectra). The mean mode and
/// every mode with a Nyquist component are zero, so the field is real and its derivatives too.
pub fn gaussian_field_k(
    n: usize,
    box_size: f64,
    seed: u64,
    power: impl Fn(f64) -> f64 + Sync,
) -> Vec<Complex64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut field: Vec<Complex64> = (0..n * n * n)
        .map(|_| Complex64::new(rng.sample::<f64, _>(StandardNormal), 0.0))
        .collect();
    let fft = Fft3::new(n);
    fft.forward(&mut field);
    let kf = 2.0 * std::f64::consts::PI / box_size;
    let cells = (n * n * n) as f64;
    let volume = box_size.powi(3);
    let nyquist = n / 2;
    let even = n.is_multiple_of(2);
    field
        .par_chunks_mut(n * n)
        .enumerate()
        .for_each(|(i, plane)| {
            let fi = frequency(i, n) as f64;
            for j in 0..n {
                let fj = frequency(j, n) as f64;
                for k in 0..n {
                    let c = &mut plane[j * n + k];
                    let on_nyquist = even && (i == nyquist || j == nyquist || k == nyquist);
                    if (i == 0 && j == 0 && k == 0) || on_nyquist {
                        *c = Complex64::default();
                        continue;
                    }
                    let fk = frequency(k, n) as f64;
                    let kmag = kf * (fi * fi + fj * fj + fk * fk).sqrt();
                    *c *= (power(kmag) * cells / volume).sqrt();
                }
            }
        });
    field
}

/// The Zel'dovich displacement field S(q) = −∇φ with ∇²φ = δ (so that δ = −∇·S), on the grid of
/// `delta_k` (Mpc/h, at the amplitude of δ). Returns one real grid per axis.
pub fn displacement_from_density(delta_k: &[Complex64], n: usize, box_size: f64) -> [Vec<f64>; 3] {
    let fft = Fft3::new(n);
    let kf = 2.0 * std::f64::consts::PI / box_size;
    let scale = 1.0 / (n * n * n) as f64;
    let component = |axis: usize| -> Vec<f64> {
        let mut s: Vec<Complex64> = delta_k.to_vec();
        s.par_chunks_mut(n * n).enumerate().for_each(|(i, plane)| {
            for j in 0..n {
                for k in 0..n {
                    let c = &mut plane[j * n + k];
                    let f = [
                        fft.derivative_factor(i),
                        fft.derivative_factor(j),
                        fft.derivative_factor(k),
                    ];
                    let k2 = kf
                        * kf
                        * ((frequency(i, n).pow(2)
                            + frequency(j, n).pow(2)
                            + frequency(k, n).pow(2)) as f64);
                    if k2 == 0.0 {
                        *c = Complex64::default();
                        continue;
                    }
                    // S_k = i k δ_k / k².
                    *c *= Complex64::new(0.0, kf * f[axis] / k2);
                }
            }
        });
        fft.inverse(&mut s);
        s.into_par_iter().map(|c| c.re * scale).collect()
    };
    [component(0), component(1), component(2)]
}

/// Lattice site of particle `index` (i slowest): the unperturbed position (i, j, k)·L/n.
pub fn lattice_site(index: usize, n: usize, box_size: f64) -> [f64; 3] {
    let spacing = box_size / n as f64;
    [
        (index / (n * n)) as f64 * spacing,
        ((index / n) % n) as f64 * spacing,
        (index % n) as f64 * spacing,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn white_noise_with_flat_spectrum_has_the_expected_variance() {
        // P = const = p0 gives a real-space variance p0 N³/V per cell.
        let (n, box_size, p0) = (16, 10.0, 2.5);
        let dk = gaussian_field_k(n, box_size, 1, |_| p0);
        let mut d = dk.clone();
        Fft3::new(n).inverse(&mut d);
        let cells = (n * n * n) as f64;
        let var: f64 = d.iter().map(|c| (c.re / cells).powi(2)).sum::<f64>() / cells;
        let imag: f64 = d.iter().map(|c| (c.im / cells).abs()).fold(0.0, f64::max);
        // Modes on Nyquist planes are removed: 1 − (1 − 1/16·…) of them; compare with the kept share.
        let kept = (n - 1).pow(3) as f64 / cells;
        let expect = p0 * cells / box_size.powi(3) * kept;
        assert!((var / expect - 1.0).abs() < 0.05, "{var} vs {expect}");
        assert!(imag < 1e-12);
    }

    #[test]
    fn displacement_divergence_recovers_density() {
        // For a single plane wave δ = cos(k x), S_x = −sin(k x)/k and −∂S_x/∂x = δ.
        let (n, box_size) = (8, 4.0);
        let mut delta: Vec<Complex64> = (0..n * n * n)
            .map(|idx| {
                let x = lattice_site(idx, n, box_size)[0];
                Complex64::new((2.0 * std::f64::consts::PI * x / box_size).cos(), 0.0)
            })
            .collect();
        Fft3::new(n).forward(&mut delta);
        let s = displacement_from_density(&delta, n, box_size);
        let k = 2.0 * std::f64::consts::PI / box_size;
        for (idx, ((sx, sy), sz)) in s[0].iter().zip(&s[1]).zip(&s[2]).enumerate() {
            let x = lattice_site(idx, n, box_size)[0];
            assert!((sx + (k * x).sin() / k).abs() < 1e-12);
            assert!(sy.abs() < 1e-12 && sz.abs() < 1e-12);
        }
    }
}
