//! Spin–spin correlations over halo pairs (§7 of the paper): η(r) = ⟨L̂·L̂′⟩ and
//! η₂(r) = ⟨(L̂·L̂′)²⟩ − 1/3 in bins of comoving separation, with jackknife errors.
//!
//! Pairs are found with a periodic cell list whose cells are at least the largest separation
//! wide, so the cost is the number of close pairs, not N². Each pair is counted once. The
//! one-sigma errors come from deleting each of n³ cubic sub-volumes in turn (a pair goes with
//! the sub-volumes of both its haloes): σ² = (n³ − 1)/n³ Σ_k (θ_k − θ̄)².

/// How the one-sigma errors of η and η₂ are estimated.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "method", rename_all = "snake_case", deny_unknown_fields)]
pub enum ErrorEstimate {
    /// Delete-one jackknife over side³ cubic sub-volumes (default side 4).
    Jackknife {
        /// Sub-volumes per side.
        side: usize,
    },
    /// Bootstrap over haloes: `samples` resamplings with replacement, seeded, a pair weighted
    /// by the product of its haloes' multiplicities.
    Bootstrap {
        /// Resamplings.
        samples: usize,
        /// Seed of the resampling.
        seed: u64,
    },
}

impl Default for ErrorEstimate {
    fn default() -> Self {
        Self::Jackknife { side: 4 }
    }
}

/// Logarithmic separation bins.
#[derive(Debug, Clone, PartialEq)]
pub struct Bins {
    edges: Vec<f64>,
}

impl Bins {
    /// `n` bins log-spaced from `r_min` to `r_max` (comoving Mpc/h); `None` unless
    /// 0 < r_min < r_max and n ≥ 1.
    pub fn log(r_min: f64, r_max: f64, n: usize) -> Option<Self> {
        if !(r_min > 0.0 && r_max > r_min && r_max.is_finite()) || n == 0 {
            return None;
        }
        let (lo, hi) = (r_min.ln(), r_max.ln());
        Some(Self {
            edges: (0..=n)
                .map(|k| (lo + (hi - lo) * k as f64 / n as f64).exp())
                .collect(),
        })
    }

    /// The bin edges.
    pub fn edges(&self) -> &[f64] {
        &self.edges
    }

    fn index(&self, r: f64) -> Option<usize> {
        let (first, last) = (self.edges[0], self.edges[self.edges.len() - 1]);
        if !(r >= first && r < last) {
            return None;
        }
        Some(self.edges.partition_point(|&e| e <= r) - 1)
    }
}

/// One separation bin.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CorrelationBin {
    /// Lower edge, Mpc/h.
    pub r_min: f64,
    /// Upper edge, Mpc/h.
    pub r_max: f64,
    /// Geometric centre, Mpc/h.
    pub r: f64,
    /// Pairs in the bin.
    pub pairs: u64,
    /// ⟨L̂·L̂′⟩; `None` without pairs.
    pub eta: Option<f64>,
    /// Its jackknife one-sigma error.
    pub eta_error: Option<f64>,
    /// ⟨(L̂·L̂′)²⟩ − 1/3.
    pub eta2: Option<f64>,
    /// Its jackknife one-sigma error.
    pub eta2_error: Option<f64>,
}

#[derive(Clone, Copy, Default)]
struct Sums {
    n: u64,
    dot: f64,
    dot2: f64,
}

impl Sums {
    fn add(&mut self, c: f64) {
        self.n += 1;
        self.dot += c;
        self.dot2 += c * c;
    }

    fn minus(&self, o: &Sums) -> Sums {
        Sums {
            n: self.n - o.n,
            dot: self.dot - o.dot,
            dot2: self.dot2 - o.dot2,
        }
    }

    fn stats(&self) -> Option<(f64, f64)> {
        (self.n > 0).then(|| {
            let n = self.n as f64;
            (self.dot / n, self.dot2 / n - 1.0 / 3.0)
        })
    }
}

fn unit(v: &[f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n > 0.0 && n.is_finite()).then(|| v.map(|c| c / n))
}

/// η and η₂ of spins `spins` at comoving positions `pos` (periodic box `box_size`) in `bins`,
/// with jackknife errors over `jackknife_side`³ sub-volumes (the errors are `None` for fewer
/// than 2 sub-volumes or an empty bin). Haloes with a zero spin are left out.
///
/// # Panics
/// If `pos` and `spins` differ in length or `box_size` is not positive.
pub fn spin_correlation(
    pos: &[[f64; 3]],
    spins: &[[f64; 3]],
    box_size: f64,
    bins: &Bins,
    jackknife_side: usize,
) -> Vec<CorrelationBin> {
    assert_eq!(pos.len(), spins.len(), "one spin per position");
    assert!(box_size > 0.0, "positive box");
    let wrap = |x: f64| crate::periodic::wrap(x, box_size);
    let haloes: Vec<([f64; 3], [f64; 3])> = pos
        .iter()
        .zip(spins)
        .filter_map(|(p, s)| Some((p.map(wrap), unit(s)?)))
        .collect();
    let n_bins = bins.edges.len() - 1;
    let side = jackknife_side.max(1);
    let n_sub = side * side * side;
    let sub_of = |p: &[f64; 3]| -> usize {
        let c = p.map(|x| ((x / box_size * side as f64) as usize).min(side - 1));
        (c[0] * side + c[1]) * side + c[2]
    };
    // per_sub[b * n_sub + k]: sums over pairs touching sub-volume k.
    let mut total = vec![Sums::default(); n_bins];
    let mut per_sub = vec![Sums::default(); n_bins * n_sub];
    let r_max = bins.edges[n_bins];
    let mut record = |i: usize, j: usize| {
        let (pi, si) = &haloes[i];
        let (pj, sj) = &haloes[j];
        let d2: f64 = (0..3)
            .map(|d| crate::periodic::min_image(pj[d] - pi[d], box_size).powi(2))
            .sum();
        let Some(b) = bins.index(d2.sqrt()) else {
            return;
        };
        let c = si[0] * sj[0] + si[1] * sj[1] + si[2] * sj[2];
        total[b].add(c);
        let (ka, kb) = (sub_of(pi), sub_of(pj));
        per_sub[b * n_sub + ka].add(c);
        if kb != ka {
            per_sub[b * n_sub + kb].add(c);
        }
    };
    // Cells at least r_max wide; with fewer than 3 per side neighbours would repeat, so all
    // pairs are visited instead.
    let cells = (box_size / r_max).floor() as usize;
    if cells < 3 {
        for i in 0..haloes.len() {
            for j in i + 1..haloes.len() {
                record(i, j);
            }
        }
    } else {
        let width = box_size / cells as f64;
        let cell_of = |p: &[f64; 3]| p.map(|x| ((x / width) as usize).min(cells - 1));
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); cells * cells * cells];
        for (i, (p, _)) in haloes.iter().enumerate() {
            let c = cell_of(p);
            members[(c[0] * cells + c[1]) * cells + c[2]].push(i);
        }
        for (i, (p, _)) in haloes.iter().enumerate() {
            let c = cell_of(p);
            for dx in [cells - 1, 0, 1] {
                for dy in [cells - 1, 0, 1] {
                    for dz in [cells - 1, 0, 1] {
                        let n = [
                            (c[0] + dx) % cells,
                            (c[1] + dy) % cells,
                            (c[2] + dz) % cells,
                        ];
                        for &j in &members[(n[0] * cells + n[1]) * cells + n[2]] {
                            if j > i {
                                record(i, j);
                            }
                        }
                    }
                }
            }
        }
    }
    (0..n_bins)
        .map(|b| {
            let (lo, hi) = (bins.edges[b], bins.edges[b + 1]);
            let stats = total[b].stats();
            let errors = (n_sub >= 2 && stats.is_some()).then(|| {
                let deleted: Vec<(f64, f64)> = (0..n_sub)
                    .filter_map(|k| total[b].minus(&per_sub[b * n_sub + k]).stats())
                    .collect();
                let m = deleted.len() as f64;
                let mean = |f: fn(&(f64, f64)) -> f64| deleted.iter().map(f).sum::<f64>() / m;
                let (m1, m2) = (mean(|d| d.0), mean(|d| d.1));
                let var = |f: fn(&(f64, f64)) -> f64, mu: f64| {
                    (m - 1.0) / m * deleted.iter().map(|d| (f(d) - mu).powi(2)).sum::<f64>()
                };
                (var(|d| d.0, m1).sqrt(), var(|d| d.1, m2).sqrt())
            });
            CorrelationBin {
                r_min: lo,
                r_max: hi,
                r: (lo * hi).sqrt(),
                pairs: total[b].n,
                eta: stats.map(|s| s.0),
                eta_error: errors.map(|e| e.0),
                eta2: stats.map(|s| s.1),
                eta2_error: errors.map(|e| e.1),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_counted_configuration_across_the_boundary() {
        // Box 10: haloes at x = 0.5 and 9.5 are 1 apart through the boundary, 0.5 and 2.5 are 2
        // apart, 9.5 and 2.5 are 3 apart.
        let pos = [[0.5, 5.0, 5.0], [9.5, 5.0, 5.0], [2.5, 5.0, 5.0]];
        let spins = [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [3.0, 3.0, 0.0]];
        let bins = Bins::log(0.9, 3.5, 3).unwrap();
        let r = spin_correlation(&pos, &spins, 10.0, &bins, 1);
        let total: u64 = r.iter().map(|b| b.pairs).sum();
        assert_eq!(total, 3);
        let find = |d: f64| r.iter().find(|b| b.r_min <= d && d < b.r_max).unwrap();
        // 1 apart: orthogonal spins; 2 apart: 45°; 3 apart: 45°.
        let b1 = find(1.0);
        assert_eq!(b1.pairs, 1);
        assert!(b1.eta.unwrap().abs() < 1e-15);
        assert!((b1.eta2.unwrap() + 1.0 / 3.0).abs() < 1e-15);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let b2 = find(2.0);
        assert!((b2.eta.unwrap() - h).abs() < 1e-15);
        assert!((b2.eta2.unwrap() - (0.5 - 1.0 / 3.0)).abs() < 1e-15);
        assert!(b2.eta_error.is_none());
    }

    #[test]
    fn identical_spins_are_perfectly_aligned() {
        let pos: Vec<[f64; 3]> = (0..200)
            .map(|i| {
                let x = i as f64;
                [(x * 7.31) % 50.0, (x * 3.17) % 50.0, (x * 11.9) % 50.0]
            })
            .collect();
        let spins = vec![[0.3, -1.0, 2.0]; pos.len()];
        let bins = Bins::log(0.5, 12.0, 6).unwrap();
        for b in spin_correlation(&pos, &spins, 50.0, &bins, 3) {
            if b.pairs > 0 {
                assert!((b.eta.unwrap() - 1.0).abs() < 1e-12);
                assert!((b.eta2.unwrap() - 2.0 / 3.0).abs() < 1e-12);
                assert!(b.eta_error.unwrap() < 1e-12);
            }
        }
    }
}
