//! The exact Fourier sums of the smoothed derivatives, summed fast: the same sum as
//! [`DisplacementField::smoothed_at_window`], over half the spectrum and with the row
//! structure of the grid exploited.
//!
//! The displacement is real, so the mode at −k is the conjugate of the one at k and the real
//! part of the two summands together is twice that of one, except where the exact sum's
//! frequencies break the symmetry: on the planes kz = 0 and kz = −N/2 (each mode's mirror lies
//! in the plane, so every mode there is summed once) and on the Nyquist rows in x or y, whose
//! mirror carries the frequency +N/2 instead of −N/2 (summed as a second term with those
//! components negated). Along a row (i, j) only kz varies, so per row and displacement
//! component five dot products over kz (Re z, kz Re z, kz² Re z, Im z, kz Im z for
//! z = S_a W e^{ik·q}) give all 27 raw derivatives once multiplied by the row's kx and ky.
//! Haloes are taken in blocks so that each row of modes is read once per block.

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use crate::field::frequency;
use crate::progress::Cancelled;

use super::{DisplacementField, RawDerivatives, SmoothedDerivatives, Tally, Window, shell_windows};

/// Haloes summed together per pass over the modes.
const BLOCK: usize = 4;

/// The displacement modes of the half spectrum kz ∈ [0, N/2] as separate real and imaginary
/// arrays, index (i·N + j)·nz + kz.
#[derive(Debug, Clone)]
pub(super) struct HalfModes {
    pub(super) nz: usize,
    pub(super) re: [Vec<f64>; 3],
    pub(super) im: [Vec<f64>; 3],
}

/// e^{i f kf x} for the frequencies f = −N/2 … N/2, index f + N/2.
fn axis_phases(n: usize, kf: f64, x: f64) -> Vec<Complex64> {
    let half = (n / 2) as i64;
    (-half..=half)
        .map(|f| Complex64::from_polar(1.0, f as f64 * kf * x))
        .collect()
}

/// One halo's state within a pass.
struct Point {
    window: Vec<f64>,
    ex: Vec<Complex64>,
    ey: Vec<Complex64>,
    /// e^{i fz kf z} per kz index of the half spectrum (the Nyquist index at −N/2).
    ez_re: Vec<f64>,
    ez_im: Vec<f64>,
    raw: RawDerivatives,
}

/// The exact sums for `points`, in order; non-finite points give NaN.
pub(super) fn sums(
    field: &DisplacementField,
    half: &HalfModes,
    points: &[([f64; 3], f64)],
    window: Window,
    third: bool,
    tally: &Tally<'_>,
) -> Result<Vec<SmoothedDerivatives>, Cancelled> {
    if points.is_empty() {
        return Ok(Vec::new());
    }
    let blocks: Vec<&[([f64; 3], f64)]> = points.chunks(BLOCK).collect();
    let done: Vec<Vec<SmoothedDerivatives>> = blocks
        .par_iter()
        .with_max_len(1)
        .map(|block| {
            tally.progress.check()?;
            let out = block_sums(field, half, block, window, third);
            for _ in 0..block.len() {
                tally.step();
            }
            Ok(out)
        })
        .collect::<Result<_, Cancelled>>()?;
    Ok(done.into_iter().flatten().collect())
}

fn block_sums(
    field: &DisplacementField,
    half: &HalfModes,
    block: &[([f64; 3], f64)],
    window: Window,
    third: bool,
) -> Vec<SmoothedDerivatives> {
    let n = field.n;
    let nz = half.nz;
    let kf = 2.0 * std::f64::consts::PI / field.box_size;
    let hn = (n / 2) as i64;
    let even = n.is_multiple_of(2);
    // kz indices summed in pairs along every ordinary row: all but 0 and the Nyquist index.
    let bulk_end = if even { n / 2 } else { nz };
    let kz: Vec<f64> = (0..nz).map(|z| frequency(z, n) as f64 * kf).collect();
    let kz2: Vec<f64> = kz.iter().map(|k| k * k).collect();
    let mut pts: Vec<Point> = block
        .iter()
        .map(|&(q, r)| {
            let r = r.abs();
            let ez: Vec<Complex64> = (0..nz)
                .map(|z| Complex64::from_polar(1.0, kz[z] * q[2]))
                .collect();
            Point {
                window: shell_windows(window, kf, n, r),
                ex: axis_phases(n, kf, q[0]),
                ey: axis_phases(n, kf, q[1]),
                ez_re: ez.iter().map(|c| c.re).collect(),
                ez_im: ez.iter().map(|c| c.im).collect(),
                raw: RawDerivatives::default(),
            }
        })
        .collect();
    let finite: Vec<bool> = block
        .iter()
        .map(|(q, r)| r.is_finite() && q.iter().all(|x| x.is_finite()))
        .collect();
    // Per kz index: 1 on the planes summed singly (0 and the Nyquist plane), 2 elsewhere.
    let weight: Vec<f64> = (0..nz)
        .map(|z| if z == 0 || z >= bulk_end { 1.0 } else { 2.0 })
        .collect();
    let mut t_re = vec![0.0; nz];
    let mut t_im = vec![0.0; nz];
    for i in 0..n {
        let fi = frequency(i, n);
        for j in 0..n {
            let fj = frequency(j, n);
            let row = (i * n + j) * nz;
            let nyquist_row = even && (fi == -hn || fj == -hn);
            let base_n2 = (fi * fi + fj * fj) as usize;
            let (kx, ky) = (fi as f64 * kf, fj as f64 * kf);
            for (p, ok) in pts.iter_mut().zip(&finite) {
                if !ok {
                    continue;
                }
                if nyquist_row {
                    nyquist_row_sums(p, half, row, (n, fi, fj), &kz, bulk_end, kf, third);
                    continue;
                }
                // The whole row at once, the weights folded into t = 2 W e^{ik·q} (k = 0
                // contributes nothing: every derivative carries a factor k).
                let pxy = p.ex[(fi + hn) as usize] * p.ey[(fj + hn) as usize];
                for z in 0..nz {
                    let w = weight[z] * p.window[base_n2 + z * z];
                    let (er, ei) = (p.ez_re[z], p.ez_im[z]);
                    t_re[z] = (pxy.re * er - pxy.im * ei) * w;
                    t_im[z] = (pxy.re * ei + pxy.im * er) * w;
                }
                for a in 0..3 {
                    let (sr, si) = (&half.re[a][row..row + nz], &half.im[a][row..row + nz]);
                    let sums = if third {
                        row_sums::<true>(sr, si, &t_re, &t_im, &kz, &kz2)
                    } else {
                        row_sums::<false>(sr, si, &t_re, &t_im, &kz, &kz2)
                    };
                    p.raw.add_row(a, kx, ky, &sums, third);
                }
            }
        }
    }
    let norm = 1.0 / (n * n * n) as f64;
    pts.iter()
        .zip(&finite)
        .map(|(p, &ok)| {
            if ok {
                p.raw.smoothed(norm, third)
            } else {
                RawDerivatives::nan()
            }
        })
        .collect()
}

/// A Nyquist row (x or y at −N/2), mode by mode: the planes summed singly, and elsewhere the
/// mode and its mirror, whose Nyquist components are +N/2.
#[allow(clippy::too_many_arguments)]
fn nyquist_row_sums(
    p: &mut Point,
    half: &HalfModes,
    row: usize,
    (n, fi, fj): (usize, i64, i64),
    kz: &[f64],
    bulk_end: usize,
    kf: f64,
    third: bool,
) {
    let nz = half.nz;
    let hn = (n / 2) as i64;
    let flip = |f: i64| if f == -hn { hn } else { f };
    for z in 0..nz {
        let mirrored = z > 0 && z < bulk_end;
        let s = [0, 1, 2].map(|a| Complex64::new(half.re[a][row + z], half.im[a][row + z]));
        let terms: &[(i64, i64)] = if mirrored {
            &[(fi, fj), (flip(fi), flip(fj))]
        } else {
            &[(fi, fj)]
        };
        for &(fx, fy) in terms {
            let fz = frequency(z, n);
            let n2 = (fx * fx + fy * fy + fz * fz) as usize;
            let phase = p.ex[(fx + hn) as usize]
                * p.ey[(fy + hn) as usize]
                * Complex64::new(p.ez_re[z], p.ez_im[z]);
            let t = phase * p.window[n2];
            let k = [fx as f64 * kf, fy as f64 * kf, kz[z]];
            p.raw.add_mode(&k, &s.map(|v| v * t), third);
        }
    }
}

/// Lanes of the row sums (independent partial sums, which the compiler keeps in vector
/// registers).
const LANES: usize = 4;

/// Along one row: [Σ Re z, Σ kz Re z, Σ kz² Re z, Σ Im z, Σ kz Im z] for z = s·t (the first
/// three only when `THIRD`).
#[inline]
fn row_sums<const THIRD: bool>(
    sr: &[f64],
    si: &[f64],
    tr: &[f64],
    ti: &[f64],
    kz: &[f64],
    kz2: &[f64],
) -> [f64; 5] {
    let len = sr.len();
    let mut acc = [[0.0; LANES]; 5];
    let chunks = len / LANES;
    for c in 0..chunks {
        let o = c * LANES;
        for l in 0..LANES {
            let (a, b, x, y) = (sr[o + l], si[o + l], tr[o + l], ti[o + l]);
            let re = a * x - b * y;
            let im = a * y + b * x;
            acc[3][l] += im;
            acc[4][l] += kz[o + l] * im;
            if THIRD {
                acc[0][l] += re;
                acc[1][l] += kz[o + l] * re;
                acc[2][l] += kz2[o + l] * re;
            }
        }
    }
    let mut out = acc.map(|lanes| lanes.iter().sum::<f64>());
    for o in chunks * LANES..len {
        let (a, b, x, y) = (sr[o], si[o], tr[o], ti[o]);
        let re = a * x - b * y;
        let im = a * y + b * x;
        out[3] += im;
        out[4] += kz[o] * im;
        if THIRD {
            out[0] += re;
            out[1] += kz[o] * re;
            out[2] += kz2[o] * re;
        }
    }
    out
}
