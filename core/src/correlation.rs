//! Spin–spin correlations over halo pairs (§7 of the paper): η(r) = ⟨L̂·L̂′⟩ and
//! η₂(r) = ⟨(L̂·L̂′)²⟩ − 1/3 in bins of comoving separation, with one-sigma errors by jackknife
//! or bootstrap ([`ErrorEstimate`]).
//!
//! # Pairs
//! Pairs are found with a periodic cell list whose cells are at least the largest separation
//! wide (so only the 27 cells around a halo's own can hold its partners; those farther from the
//! halo than the largest separation are skipped), and by visiting all pairs when fewer than 3
//! cells fit along a side. Each pair is counted once, and a halo is never paired with itself.
//! Separations are binned by comparing their squares with thresholds that give exactly the bins
//! of the separations themselves. Haloes with a zero spin are left out.
//!
//! # Errors
//! Both estimates are one-sigma errors on each bin's η and η₂ (θ below):
//! - **Jackknife** over m = n³ cubic sub-volumes: θ_k is the estimate with sub-volume k deleted
//!   (a pair goes with the sub-volumes of both its haloes), and
//!   σ² = (m − 1)/m Σ_k (θ_k − θ̄)², θ̄ the mean of the θ_k.
//! - **Bootstrap** over haloes: each of B resamples draws N haloes (those with a spin) with
//!   replacement, giving halo i a multiplicity w_i, and weights a pair by w_i w_j. θ_b is
//!   resample b's weighted estimate, Σ w_i w_j c_ij / Σ w_i w_j with c = L̂·L̂′ for η and
//!   (L̂·L̂′)² − 1/3 for η₂, and σ² = 1/(B − 1) Σ_b (θ_b − θ̄)², θ̄ the mean of the θ_b.
//!
//! A bin has no error when one deletion or resample leaves it without pairs (its θ is then
//! undefined: a bin whose pairs all touch one sub-volume, such as a single pair, would
//! otherwise get the zero spread of the deletions that keep it), or with fewer than two
//! sub-volumes or resamples.
//!
//! Bootstrapping haloes overestimates the scatter of a pair statistic. The multiplicities are
//! nearly independent Poisson(1) variables, so ⟨w²⟩ = 2 and a pair's weight w_i w_j scatters
//! about its mean of 1 with variance 3, where resampling the pairs would give 1. When the
//! spins of different haloes are uncorrelated (the null hypothesis of §7), so are the c_ij of
//! different pairs, and the bootstrap variance is three times the true one: σ is √3 too large
//! and about 92 % of bins, not 68 %, fall within it. The test with isotropic spins measures
//! 1.72 for the ratio to the true σ (and 1.14 for a jackknife over 3³ sub-volumes).
//!
//! # Cost and determinism
//! The pair pass runs on rayon over fixed chunks of haloes and adds the chunks' sums in a fixed
//! tree, so the result is the same to the bit on any number of threads. Haloes are put in a
//! canonical order (by spin, then position) before anything else, so the result does not depend
//! on the order of the input either; the bootstrap draws are made over that order, and since it
//! starts with the spins they survive a translation of the box.
//!
//! The bootstrap adds every resample's weighted sums during the one pass over pairs, from an
//! N × B matrix of 16-bit multiplicities (2 bytes per halo and resample): per pair it costs
//! about 5B additions and multiplications on top of the pair search. For 10⁵ haloes in a
//! 150 Mpc/h box and separations up to 20 Mpc/h (5·10⁷ pairs) on two cores, the jackknife
//! takes 0.44 s and a bootstrap of 100 resamples 1.7 s (`benches/correlation.rs`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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

    fn n_bins(&self) -> usize {
        self.edges.len() - 1
    }

    /// The bin of separation `r`, the definition [`SquaredEdges`] follows.
    #[cfg(test)]
    fn index(&self, r: f64) -> Option<usize> {
        let (first, last) = (self.edges[0], self.edges[self.edges.len() - 1]);
        if !(r >= first && r < last) {
            return None;
        }
        Some(self.edges.partition_point(|&e| e <= r) - 1)
    }
}

/// How the errors of [`spin_correlation`] are estimated (see the module docs for the
/// definitions).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "method", rename_all = "snake_case", deny_unknown_fields)]
pub enum ErrorEstimate {
    /// Delete-one jackknife over side³ cubic sub-volumes (default side 4).
    Jackknife {
        /// Sub-volumes per side of the box.
        side: usize,
    },
    /// Bootstrap over haloes: `samples` resamplings with replacement, seeded, a pair weighted
    /// by the product of its haloes' multiplicities.
    Bootstrap {
        /// Number of resamples B.
        samples: usize,
        /// Seed of the ChaCha8 stream the resamples are drawn from.
        seed: u64,
    },
}

impl Default for ErrorEstimate {
    fn default() -> Self {
        Self::Jackknife { side: 4 }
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
    /// Its one-sigma error.
    pub eta_error: Option<f64>,
    /// ⟨(L̂·L̂′)²⟩ − 1/3.
    pub eta2: Option<f64>,
    /// Its one-sigma error.
    pub eta2_error: Option<f64>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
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

    fn merge(&mut self, o: &Sums) {
        self.n += o.n;
        self.dot += o.dot;
        self.dot2 += o.dot2;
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

/// Haloes in the order the pair pass visits them: by cell, then by the canonical rank.
struct Catalogue {
    box_size: f64,
    pos: Vec<[f64; 3]>,
    spin: Vec<[f64; 3]>,
    /// The visiting index of the halo of each canonical rank.
    by_rank: Vec<u32>,
    /// The input index of each visited halo.
    #[cfg(test)]
    input: Vec<usize>,
    grid: Option<Grid>,
}

/// A periodic cell list over the visiting order: cell k holds haloes start[k]..start[k + 1].
struct Grid {
    cells: usize,
    start: Vec<u32>,
    cell: Vec<u32>,
}

/// Cells per side for pair separations below `r_max`: at least `r_max` wide, and no more cells
/// than about one per halo; below 3 the pairs are all visited instead.
fn cells_per_side(box_size: f64, r_max: f64, n: usize) -> usize {
    let widest = (box_size / r_max).floor();
    let enough = ((n as f64).cbrt().ceil()).max(3.0);
    widest.min(enough) as usize
}

impl Catalogue {
    fn new(pos: &[[f64; 3]], spins: &[[f64; 3]], box_size: f64, r_max: f64) -> Self {
        let wrap = |x: f64| crate::periodic::wrap(x, box_size);
        let mut kept: Vec<(usize, [f64; 3], [f64; 3])> = pos
            .iter()
            .zip(spins)
            .enumerate()
            .filter_map(|(i, (p, s))| Some((i, p.map(wrap), unit(s)?)))
            .collect();
        assert!(u32::try_from(kept.len()).is_ok(), "fewer than 2³² haloes");
        // The canonical order: by the input spin's bits, then the wrapped position's, so it
        // depends neither on the input order nor (but for equal spins) on the box origin.
        let key = |&(i, p, _): &(usize, [f64; 3], [f64; 3])| {
            let s = spins[i];
            [s[0], s[1], s[2], p[0], p[1], p[2]].map(f64::to_bits)
        };
        kept.sort_unstable_by_key(key);
        let n = kept.len();
        let cells = cells_per_side(box_size, r_max, n);
        let (order, grid) = if cells < 3 {
            ((0..n).collect::<Vec<_>>(), None)
        } else {
            let width = box_size / cells as f64;
            let cell_of = |p: &[f64; 3]| {
                let c = p.map(|x| ((x / width) as usize).min(cells - 1));
                (c[0] * cells + c[1]) * cells + c[2]
            };
            let n_cells = cells * cells * cells;
            let of_rank: Vec<usize> = kept.iter().map(|h| cell_of(&h.1)).collect();
            let mut start = vec![0u32; n_cells + 1];
            for &c in &of_rank {
                start[c + 1] += 1;
            }
            for k in 0..n_cells {
                start[k + 1] += start[k];
            }
            // A stable counting sort by cell keeps the canonical order within a cell.
            let mut next = start.clone();
            let mut order = vec![0usize; n];
            for (rank, &c) in of_rank.iter().enumerate() {
                order[next[c] as usize] = rank;
                next[c] += 1;
            }
            let cell = order.iter().map(|&r| of_rank[r] as u32).collect();
            (order, Some(Grid { cells, start, cell }))
        };
        let mut by_rank = vec![0u32; n];
        for (visit, &rank) in order.iter().enumerate() {
            by_rank[rank] = visit as u32;
        }
        Self {
            box_size,
            pos: order.iter().map(|&r| kept[r].1).collect(),
            spin: order.iter().map(|&r| kept[r].2).collect(),
            by_rank,
            #[cfg(test)]
            input: order.iter().map(|&r| kept[r].0).collect(),
            grid,
        }
    }

    fn len(&self) -> usize {
        self.pos.len()
    }

    /// The partners j > i of halo i (in visiting order, so every pair once) inside the bins.
    /// `near` is scratch space.
    fn partners(
        &self,
        i: usize,
        edges2: &SquaredEdges,
        near: &mut Vec<(u32, f64)>,
        out: &mut Vec<Partner>,
    ) {
        let (lo2, hi2) = (edges2.first(), edges2.last());
        let (l, half) = (self.box_size, 0.5 * self.box_size);
        let mut end = 0;
        match &self.grid {
            None => {
                // Wrapped positions differ by less than a box, so one image shift is enough.
                let image = |_, d: f64| {
                    if d > half {
                        d - l
                    } else if d < -half {
                        d + l
                    } else {
                        d
                    }
                };
                end = self.scan(i, i + 1..self.len(), (lo2, hi2), image, near, end);
            }
            Some(g) => {
                let cells = g.cells;
                let c = g.cell[i] as usize;
                let same = |_, d: f64| d;
                end = self.scan(
                    i,
                    i + 1..g.start[c + 1] as usize,
                    (lo2, hi2),
                    same,
                    near,
                    end,
                );
                let cc = [c / (cells * cells), (c / cells) % cells, c % cells];
                // How far the halo is from the lower and upper faces of its cell along each
                // axis, less a margin for the rounding of cell membership and separations: a
                // neighbour cell whose nearest face is hi2 or more away is skipped.
                let width = self.box_size / cells as f64;
                let margin = 1e-9 * self.box_size;
                let p = self.pos[i];
                let gaps = [0, 1, 2].map(|d| {
                    let below = p[d] - cc[d] as f64 * width;
                    let above = (cc[d] + 1) as f64 * width - p[d];
                    [(below - margin).max(0.0), (above - margin).max(0.0)]
                });
                // Per axis and step −1, 0, +1: the neighbour's coordinate, the squared gap to
                // it, and the image shift through the boundary (the minimum image of a pair
                // in range, since a cell is at least r_max wide and there are 3 or more).
                let step = |d: usize| {
                    let down = if cc[d] == 0 { -l } else { 0.0 };
                    let up = if cc[d] == cells - 1 { l } else { 0.0 };
                    [
                        ((cc[d] + cells - 1) % cells, gaps[d][0].powi(2), down),
                        (cc[d], 0.0, 0.0),
                        ((cc[d] + 1) % cells, gaps[d][1].powi(2), up),
                    ]
                };
                let (sx, sy, sz) = (step(0), step(1), step(2));
                for &(x, gx, shift_x) in &sx {
                    for &(y, gy, shift_y) in &sy {
                        for &(z, gz, shift_z) in &sz {
                            let k = (x * cells + y) * cells + z;
                            // The 27 neighbours are distinct; a pair of cells is visited from
                            // the lower one.
                            if k <= c || gx + gy + gz >= hi2 {
                                continue;
                            }
                            let range = g.start[k] as usize..g.start[k + 1] as usize;
                            let shift = [shift_x, shift_y, shift_z];
                            // Adding a zero shift changes no bit.
                            let image = |axis: usize, d: f64| d + shift[axis];
                            end = self.scan(i, range, (lo2, hi2), image, near, end);
                        }
                    }
                }
            }
        }
        let s = self.spin[i];
        out.clear();
        out.extend(near[..end].iter().map(|&(j, d2)| {
            let t = &self.spin[j as usize];
            Partner {
                j,
                bin: edges2.bin(d2) as u32,
                c: s[0] * t[0] + s[1] * t[1] + s[2] * t[2],
            }
        }));
    }

    /// Writes the haloes j in `range` with lo2 ≤ |x_j − x_i|² < hi2 (the difference per axis
    /// taken to its image by `image(axis, difference)`), with their squared separations, to
    /// `near` from `end` on; returns the new end.
    #[inline(always)]
    fn scan(
        &self,
        i: usize,
        range: std::ops::Range<usize>,
        (lo2, hi2): (f64, f64),
        image: impl Fn(usize, f64) -> f64,
        near: &mut Vec<(u32, f64)>,
        mut end: usize,
    ) -> usize {
        if near.len() < end + range.len() {
            near.resize(end + range.len(), (0, 0.0));
        }
        let p = self.pos[i];
        // Every candidate is written and only the kept ones advance the end, which spares the
        // pass a branch it would mispredict.
        for (q, j) in self.pos[range.clone()].iter().zip(range) {
            let (dx, dy, dz) = (
                image(0, q[0] - p[0]),
                image(1, q[1] - p[1]),
                image(2, q[2] - p[2]),
            );
            let d2 = dx * dx + dy * dy + dz * dz;
            near[end] = (j as u32, d2);
            end += usize::from((d2 >= lo2) & (d2 < hi2));
        }
        end
    }
}

/// Bin edges as thresholds on squared separations: t_k is the least d² whose square root is
/// at least the edge r_k, so comparing d² with t_k decides exactly as comparing √d² with r_k
/// would (the square root is correctly rounded, hence monotonic), without taking it.
struct SquaredEdges(Vec<f64>);

impl SquaredEdges {
    fn new(bins: &Bins) -> Self {
        Self(
            bins.edges
                .iter()
                .map(|&r| {
                    let mut t = r * r;
                    while t > 0.0 && t.next_down().sqrt() >= r {
                        t = t.next_down();
                    }
                    while t.sqrt() < r {
                        t = t.next_up();
                    }
                    t
                })
                .collect(),
        )
    }

    fn first(&self) -> f64 {
        self.0[0]
    }

    fn last(&self) -> f64 {
        self.0[self.0.len() - 1]
    }

    /// The bin of a squared separation in [first, last).
    fn bin(&self, d2: f64) -> usize {
        self.0[1..self.0.len() - 1]
            .iter()
            .map(|&t| usize::from(d2 >= t))
            .sum()
    }
}

#[derive(Clone, Copy)]
struct Partner {
    j: u32,
    bin: u32,
    c: f64,
}

/// Bootstrap multiplicities, one row of `samples` per halo in visiting order.
struct Multiplicities {
    samples: usize,
    w: Vec<u16>,
}

impl Multiplicities {
    /// `samples` resamples of the catalogue's haloes with replacement, drawn by canonical rank
    /// from one ChaCha8 stream: resample after resample, N draws each.
    fn draw(cat: &Catalogue, samples: usize, seed: u64) -> Self {
        let n = cat.len();
        let mut w = vec![0u16; n * samples];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for s in 0..samples {
            for _ in 0..n {
                let rank = rng.random_range(0..n as u64) as usize;
                let m = &mut w[cat.by_rank[rank] as usize * samples + s];
                // A multiplicity of 2¹⁶ needs 65536 of N draws to pick one halo: impossible
                // below that many haloes, and above it less likely than 10⁻²⁸⁰⁰⁰⁰ (the
                // Poisson(1) tail).
                *m = m.checked_add(1).expect("a multiplicity below 2¹⁶");
            }
        }
        Self { samples, w }
    }

    fn row(&self, i: usize) -> &[u16] {
        &self.w[i * self.samples..(i + 1) * self.samples]
    }
}

/// Sums over the pairs of a range of haloes: the plain ones per bin, per bin and jackknife
/// sub-volume, and the bootstrap-weighted ones per bin and resample.
#[derive(Debug, Clone, PartialEq)]
struct PairSums {
    total: Vec<Sums>,
    /// `per_sub[b * n_sub + k]`: sums over pairs touching sub-volume k.
    per_sub: Vec<Sums>,
    /// `weighted[(b * 3 + q) * samples + s]`: Σ w_i w_j c^q over resample s's pairs in bin b.
    weighted: Vec<f64>,
}

impl PairSums {
    fn merge(mut self, o: PairSums) -> PairSums {
        for (a, b) in self.total.iter_mut().zip(&o.total) {
            a.merge(b);
        }
        for (a, b) in self.per_sub.iter_mut().zip(&o.per_sub) {
            a.merge(b);
        }
        for (a, b) in self.weighted.iter_mut().zip(&o.weighted) {
            *a += b;
        }
        self
    }
}

/// Jackknife sub-volumes: side³ cubes, the sub-volume of each halo in visiting order.
struct SubVolumes {
    n_sub: usize,
    of: Vec<u32>,
}

impl SubVolumes {
    fn new(cat: &Catalogue, side: usize) -> Self {
        let l = cat.box_size;
        let of = cat
            .pos
            .iter()
            .map(|p| {
                let c = p.map(|x| ((x / l * side as f64) as usize).min(side - 1));
                ((c[0] * side + c[1]) * side + c[2]) as u32
            })
            .collect();
        Self {
            n_sub: side * side * side,
            of,
        }
    }
}

/// Haloes per leaf of the pair pass: fixed, so the sums do not depend on the thread count.
const CHUNK: usize = 256;

/// The sums over all pairs: leaves of `CHUNK` haloes on rayon, added in a fixed binary tree.
fn pair_sums(
    cat: &Catalogue,
    bins: &Bins,
    subs: Option<&SubVolumes>,
    weights: Option<&Multiplicities>,
) -> PairSums {
    let n_chunks = cat.len().div_ceil(CHUNK).max(1);
    tree_sums(cat, bins, subs, weights, 0..n_chunks)
}

fn tree_sums(
    cat: &Catalogue,
    bins: &Bins,
    subs: Option<&SubVolumes>,
    weights: Option<&Multiplicities>,
    chunks: std::ops::Range<usize>,
) -> PairSums {
    if chunks.len() == 1 {
        let lo = chunks.start * CHUNK;
        return chunk_sums(cat, bins, subs, weights, lo..cat.len().min(lo + CHUNK));
    }
    let mid = chunks.start + chunks.len() / 2;
    let (a, b) = rayon::join(
        || tree_sums(cat, bins, subs, weights, chunks.start..mid),
        || tree_sums(cat, bins, subs, weights, mid..chunks.end),
    );
    a.merge(b)
}

fn chunk_sums(
    cat: &Catalogue,
    bins: &Bins,
    subs: Option<&SubVolumes>,
    weights: Option<&Multiplicities>,
    haloes: std::ops::Range<usize>,
) -> PairSums {
    let n_bins = bins.n_bins();
    let n_sub = subs.map_or(0, |s| s.n_sub);
    let samples = weights.map_or(0, |w| w.samples);
    let mut out = PairSums {
        total: vec![Sums::default(); n_bins],
        per_sub: vec![Sums::default(); n_bins * n_sub],
        weighted: vec![0.0; n_bins * 3 * samples],
    };
    let edges2 = SquaredEdges::new(bins);
    let (mut near, mut partners) = (Vec::new(), Vec::new());
    // Partners grouped by bin: (j, c) at by_bin[offset[b]..offset[b + 1]].
    let mut by_bin: Vec<(u32, f64)> = Vec::new();
    let mut offset = vec![0usize; n_bins + 1];
    let mut next = offset.clone();
    let mut group_sums = GroupSums::new(samples);
    for i in haloes {
        cat.partners(i, &edges2, &mut near, &mut partners);
        for p in &partners {
            let b = p.bin as usize;
            out.total[b].add(p.c);
            if let Some(subs) = subs {
                let (ka, kb) = (subs.of[i] as usize, subs.of[p.j as usize] as usize);
                out.per_sub[b * n_sub + ka].add(p.c);
                if kb != ka {
                    out.per_sub[b * n_sub + kb].add(p.c);
                }
            }
        }
        let Some(w) = weights else { continue };
        offset.fill(0);
        for p in &partners {
            offset[p.bin as usize + 1] += 1;
        }
        for b in 0..n_bins {
            offset[b + 1] += offset[b];
        }
        by_bin.resize(partners.len(), (0, 0.0));
        next.clone_from(&offset);
        for p in &partners {
            by_bin[next[p.bin as usize]] = (p.j, p.c);
            next[p.bin as usize] += 1;
        }
        let wi = w.row(i);
        for b in 0..n_bins {
            let group = &by_bin[offset[b]..offset[b + 1]];
            if group.is_empty() {
                continue;
            }
            let acc = &mut out.weighted[b * 3 * samples..(b + 1) * 3 * samples];
            let (acc_n, rest) = acc.split_at_mut(samples);
            let (acc_c, acc_c2) = rest.split_at_mut(samples);
            add_weighted(w, wi, group, &mut group_sums, acc_n, acc_c, acc_c2);
        }
    }
    out
}

/// Per-resample sums over one halo's partners in one bin: Σ_j w_j (exact, as integers),
/// Σ_j w_j c and Σ_j w_j c².
struct GroupSums {
    n: Vec<u32>,
    c1: Vec<f64>,
    c2: Vec<f64>,
}

impl GroupSums {
    fn new(samples: usize) -> Self {
        Self {
            n: vec![0; samples],
            c1: vec![0.0; samples],
            c2: vec![0.0; samples],
        }
    }
}

/// Halo i's partners in one bin: Σ_j w_j (1, c, c²) for each resample, times w_i, added to
/// the bin's sums.
fn add_weighted(
    w: &Multiplicities,
    wi: &[u16],
    group: &[(u32, f64)],
    sums: &mut GroupSums,
    acc_n: &mut [f64],
    acc_c: &mut [f64],
    acc_c2: &mut [f64],
) {
    let m = w.samples;
    let (n, c1, c2) = (&mut sums.n[..m], &mut sums.c1[..m], &mut sums.c2[..m]);
    n.fill(0);
    c1.fill(0.0);
    c2.fill(0.0);
    // Four partners at a time, each resample's sums loaded and stored once for the four but
    // added in the same order as one at a time.
    let mut quads = group.chunks_exact(4);
    for quad in &mut quads {
        let quad: &[(u32, f64); 4] = quad.try_into().unwrap();
        let rows = quad.map(|(j, _)| &w.row(j as usize)[..m]);
        let c = quad.map(|(_, c)| c);
        let cc = c.map(|c| c * c);
        for s in 0..m {
            let k = rows.map(|r| r[s]);
            n[s] += u32::from(k[0]) + u32::from(k[1]) + u32::from(k[2]) + u32::from(k[3]);
            let x = k.map(f64::from);
            c1[s] = c1[s] + x[0] * c[0] + x[1] * c[1] + x[2] * c[2] + x[3] * c[3];
            c2[s] = c2[s] + x[0] * cc[0] + x[1] * cc[1] + x[2] * cc[2] + x[3] * cc[3];
        }
    }
    for &(j, c) in quads.remainder() {
        let (row, cc) = (&w.row(j as usize)[..m], c * c);
        for s in 0..m {
            n[s] += u32::from(row[s]);
            let x = f64::from(row[s]);
            c1[s] += x * c;
            c2[s] += x * cc;
        }
    }
    for s in 0..m {
        let x = f64::from(wi[s]);
        acc_n[s] += x * f64::from(n[s]);
        acc_c[s] += x * c1[s];
        acc_c2[s] += x * c2[s];
    }
}

/// The standard deviations of the two estimates over `values`, with `norm(m)` the factor of
/// Σ(θ − θ̄)² for m values; `None` for fewer than two.
fn scatter(values: &[(f64, f64)], norm: impl Fn(f64) -> f64) -> Option<(f64, f64)> {
    if values.len() < 2 {
        return None;
    }
    let m = values.len() as f64;
    let mean = |f: fn(&(f64, f64)) -> f64| values.iter().map(f).sum::<f64>() / m;
    let (m1, m2) = (mean(|d| d.0), mean(|d| d.1));
    let var = |f: fn(&(f64, f64)) -> f64, mu: f64| {
        norm(m) * values.iter().map(|d| (f(d) - mu).powi(2)).sum::<f64>()
    };
    Some((var(|d| d.0, m1).sqrt(), var(|d| d.1, m2).sqrt()))
}

/// The jackknife errors of a bin from its sums and those over the pairs touching each
/// sub-volume.
/// A deletion that empties the bin leaves its estimate undefined, and so the error: a bin
/// whose pairs all touch one sub-volume (a single pair, say) has none, rather than a zero
/// spread of the deletions that keep it.
fn jackknife_error(total: &Sums, per_sub: &[Sums]) -> Option<(f64, f64)> {
    let deleted: Option<Vec<(f64, f64)>> = per_sub.iter().map(|s| total.minus(s).stats()).collect();
    scatter(&deleted?, |m| (m - 1.0) / m)
}

impl PairSums {
    /// The bootstrap errors of bin `b` from its weighted sums over `samples` resamples.
    fn bootstrap_error(&self, b: usize, samples: usize) -> Option<(f64, f64)> {
        let at = |q: usize| &self.weighted[(b * 3 + q) * samples..(b * 3 + q + 1) * samples];
        let (n, c1, c2) = (at(0), at(1), at(2));
        // As for the jackknife, a resample without pairs in the bin leaves it undefined.
        let resampled: Option<Vec<(f64, f64)>> = (0..samples)
            .map(|s| (n[s] > 0.0).then(|| (c1[s] / n[s], c2[s] / n[s] - 1.0 / 3.0)))
            .collect();
        scatter(&resampled?, |m| 1.0 / (m - 1.0))
    }
}

/// η and η₂ of spins `spins` at comoving positions `pos` (periodic box `box_size`) in `bins`,
/// with one-sigma errors estimated by `errors` (`None` in an empty bin, and with fewer than 2
/// sub-volumes or resamples, or when one of them empties the bin). Haloes with a zero spin are
/// left out.
///
/// The result does not depend on the order of the haloes, and is the same to the bit on any
/// number of threads.
///
/// # Panics
/// If `pos` and `spins` differ in length, `box_size` is not positive, or there are 2³² haloes
/// or more.
pub fn spin_correlation(
    pos: &[[f64; 3]],
    spins: &[[f64; 3]],
    box_size: f64,
    bins: &Bins,
    errors: &ErrorEstimate,
) -> Vec<CorrelationBin> {
    assert_eq!(pos.len(), spins.len(), "one spin per position");
    assert!(box_size > 0.0, "positive box");
    let n_bins = bins.n_bins();
    let cat = Catalogue::new(pos, spins, box_size, bins.edges[n_bins]);
    let (subs, weights) = match *errors {
        ErrorEstimate::Jackknife { side } => (Some(SubVolumes::new(&cat, side.max(1))), None),
        ErrorEstimate::Bootstrap { samples, seed } => {
            (None, Some(Multiplicities::draw(&cat, samples, seed)))
        }
    };
    let sums = pair_sums(&cat, bins, subs.as_ref(), weights.as_ref());
    (0..n_bins)
        .map(|b| {
            let (lo, hi) = (bins.edges[b], bins.edges[b + 1]);
            let total = sums.total[b];
            let stats = total.stats();
            let errors = stats.and(match (&subs, &weights) {
                (Some(subs), _) => {
                    jackknife_error(&total, &sums.per_sub[b * subs.n_sub..(b + 1) * subs.n_sub])
                }
                (None, Some(w)) => sums.bootstrap_error(b, w.samples),
                (None, None) => None,
            });
            CorrelationBin {
                r_min: lo,
                r_max: hi,
                r: (lo * hi).sqrt(),
                pairs: total.n,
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

    const H: f64 = std::f64::consts::FRAC_1_SQRT_2;

    // Box 10: haloes at x = 0.5 and 9.5 are 1 apart through the boundary, 0.5 and 2.5 are 2
    // apart, 9.5 and 2.5 are 3 apart.
    const POS: [[f64; 3]; 3] = [[0.5, 5.0, 5.0], [9.5, 5.0, 5.0], [2.5, 5.0, 5.0]];
    const SPINS: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [3.0, 3.0, 0.0]];

    /// r_max 3.5 leaves 2 cells a side, so every pair is visited; 3.3 makes a cell list of 3.
    const R_MAX: [f64; 2] = [3.5, 3.3];

    #[test]
    fn a_hand_counted_configuration_across_the_boundary() {
        for r_max in R_MAX {
            let bins = Bins::log(0.9, r_max, 3).unwrap();
            let r = spin_correlation(
                &POS,
                &SPINS,
                10.0,
                &bins,
                &ErrorEstimate::Jackknife { side: 1 },
            );
            let total: u64 = r.iter().map(|b| b.pairs).sum();
            assert_eq!(total, 3);
            let find = |d: f64| r.iter().find(|b| b.r_min <= d && d < b.r_max).unwrap();
            // 1 apart: orthogonal spins; 2 apart: 45°; 3 apart: 45°.
            let b1 = find(1.0);
            assert_eq!(b1.pairs, 1);
            assert!(b1.eta.unwrap().abs() < 1e-15);
            assert!((b1.eta2.unwrap() + 1.0 / 3.0).abs() < 1e-15);
            for d in [2.0, 3.0] {
                let b = find(d);
                assert_eq!(b.pairs, 1);
                assert!((b.eta.unwrap() - H).abs() < 1e-15);
                assert!((b.eta2.unwrap() - (0.5 - 1.0 / 3.0)).abs() < 1e-15);
                assert!(b.eta_error.is_none());
            }
        }
    }

    /// The multiplicities `given[s][input index]` in the catalogue's visiting order.
    fn given(cat: &Catalogue, given: &[[u16; 3]]) -> Multiplicities {
        let samples = given.len();
        let mut w = vec![0u16; cat.len() * samples];
        for (visit, &input) in cat.input.iter().enumerate() {
            for (s, m) in given.iter().enumerate() {
                w[visit * samples + s] = m[input];
            }
        }
        Multiplicities { samples, w }
    }

    #[test]
    fn bootstrap_weights_of_a_hand_counted_configuration() {
        // Two resamples given by hand (multiplicities of haloes 0, 1, 2): (2, 1, 0) keeps only
        // the 1-apart pair, with weight 2; (1, 3, 2) keeps all three, with weights 3, 2, 6.
        for r_max in R_MAX {
            let bins = Bins::log(0.9, r_max, 3).unwrap();
            let cat = Catalogue::new(&POS, &SPINS, 10.0, r_max);
            assert_eq!(cat.grid.is_some(), r_max < 3.4);
            let sums = pair_sums(
                &cat,
                &bins,
                None,
                Some(&given(&cat, &[[2, 1, 0], [1, 3, 2]])),
            );
            let at = |d: f64, q: usize| {
                let b = bins.index(d).unwrap();
                &sums.weighted[(b * 3 + q) * 2..(b * 3 + q + 1) * 2]
            };
            // 1 apart: c = 0.
            assert_eq!(at(1.0, 0), [2.0, 3.0]);
            assert_eq!(at(1.0, 1), [0.0, 0.0]);
            assert_eq!(at(1.0, 2), [0.0, 0.0]);
            // 2 apart (haloes 0 and 2) and 3 apart (1 and 2): c = 1/√2.
            for (d, weight) in [(2.0, 2.0), (3.0, 6.0)] {
                assert_eq!(at(d, 0), [0.0, weight]);
                assert_eq!(at(d, 1)[0], 0.0);
                assert!((at(d, 1)[1] - weight * H).abs() < 1e-14);
                assert!((at(d, 2)[1] - weight * 0.5).abs() < 1e-14);
            }
            let plain: u64 = sums.total.iter().map(|s| s.n).sum();
            assert_eq!(plain, 3);
        }
    }

    #[test]
    fn bootstrap_errors_of_a_hand_counted_configuration() {
        // One bin holding all three pairs (c = 0, 1/√2, 1/√2), and three resamples:
        // (2, 1, 0): weights 2, 0, 0, so η = 0 and η₂ = −1/3;
        // (1, 3, 2): weights 3, 2, 6, so η = 8/(11√2) and η₂ = 4/11 − 1/3;
        // (1, 1, 1): η = 2/(3√2) and η₂ = 0.
        let bins = Bins::log(0.9, 3.5, 1).unwrap();
        let cat = Catalogue::new(&POS, &SPINS, 10.0, 3.5);
        let w = given(&cat, &[[2, 1, 0], [1, 3, 2], [1, 1, 1]]);
        let sums = pair_sums(&cat, &bins, None, Some(&w));
        let sd = |v: [f64; 3]| {
            let mean = v.iter().sum::<f64>() / 3.0;
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 2.0).sqrt()
        };
        let eta = sd([0.0, 8.0 * H / 11.0, 2.0 * H / 3.0]);
        let eta2 = sd([-1.0 / 3.0, 4.0 / 11.0 - 1.0 / 3.0, 0.0]);
        let (e, e2) = sums.bootstrap_error(0, 3).unwrap();
        assert!(
            (e - eta).abs() < 1e-15 && (e2 - eta2).abs() < 1e-15,
            "{e} {e2}"
        );
        // A resample without a pair, (0, 0, 1), leaves the bin's error undefined.
        let w = given(&cat, &[[2, 1, 0], [1, 3, 2], [1, 1, 1], [0, 0, 1]]);
        assert_eq!(
            pair_sums(&cat, &bins, None, Some(&w)).bootstrap_error(0, 4),
            None
        );
    }

    #[test]
    fn squared_edges_bin_as_the_square_root_would() {
        let bins = Bins::log(0.3, 20.0, 10).unwrap();
        let edges2 = SquaredEdges::new(&bins);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let by_root = |d2: f64| bins.index(d2.sqrt());
        let by_square =
            |d2: f64| (d2 >= edges2.first() && d2 < edges2.last()).then(|| edges2.bin(d2));
        for &r in bins.edges() {
            // The few representable squares on either side of each edge.
            let mut d2 = (r * r).next_down().next_down().next_down();
            for _ in 0..6 {
                assert_eq!(by_root(d2), by_square(d2), "{d2}");
                d2 = d2.next_up();
            }
        }
        for _ in 0..100_000 {
            let d2 = rng.random_range(0.0..500.0f64);
            assert_eq!(by_root(d2), by_square(d2), "{d2}");
        }
    }

    #[test]
    fn bootstrap_draws_are_multinomial_and_follow_the_seed() {
        let pos: Vec<[f64; 3]> = (0..500).map(|i| [i as f64 * 0.1, 1.0, 2.0]).collect();
        let spins: Vec<[f64; 3]> = (0..500).map(|i| [1.0, i as f64, 0.5]).collect();
        let cat = Catalogue::new(&pos, &spins, 50.0, 5.0);
        let a = Multiplicities::draw(&cat, 30, 7);
        for s in 0..30 {
            let total: u32 = (0..500).map(|i| u32::from(a.row(i)[s])).sum();
            assert_eq!(total, 500);
        }
        // About e⁻¹ of the haloes are left out of a resample.
        let zeros = a.w.iter().filter(|&&m| m == 0).count() as f64 / a.w.len() as f64;
        assert!((zeros - (-1.0f64).exp()).abs() < 0.02, "{zeros}");
        assert_eq!(Multiplicities::draw(&cat, 30, 7).w, a.w);
        assert_ne!(Multiplicities::draw(&cat, 30, 8).w, a.w);
    }

    #[test]
    fn cell_list_and_all_pairs_give_the_same_sums() {
        // The same haloes with a cell list (box 60, r_max 12: 5 cells) and visiting all pairs
        // (the same bins, but a catalogue built for r_max 30: 2 cells).
        let pos: Vec<[f64; 3]> = (0..400)
            .map(|i| {
                let x = i as f64;
                [(x * 7.31) % 60.0, (x * 3.17) % 60.0, (x * 11.9) % 60.0]
            })
            .collect();
        let spins: Vec<[f64; 3]> = (0..400)
            .map(|i| {
                let x = i as f64;
                [x.sin(), (2.0 * x).cos(), (0.7 * x).sin()]
            })
            .collect();
        let bins = Bins::log(1.0, 12.0, 4).unwrap();
        let cells = Catalogue::new(&pos, &spins, 60.0, 12.0);
        let all = Catalogue::new(&pos, &spins, 60.0, 30.0);
        assert!(cells.grid.is_some() && all.grid.is_none());
        let w = Multiplicities::draw(&all, 5, 1);
        // The same multiplicities by input index for the other order.
        let mut w2 = vec![0u16; w.w.len()];
        for (visit, &input) in cells.input.iter().enumerate() {
            let other = all.input.iter().position(|&k| k == input).unwrap();
            w2[visit * 5..visit * 5 + 5].copy_from_slice(w.row(other));
        }
        let w2 = Multiplicities { samples: 5, w: w2 };
        let a = pair_sums(&cells, &bins, None, Some(&w2));
        let b = pair_sums(&all, &bins, None, Some(&w));
        for (x, y) in a.total.iter().zip(&b.total) {
            assert_eq!(x.n, y.n);
            assert!((x.dot - y.dot).abs() < 1e-10 && (x.dot2 - y.dot2).abs() < 1e-10);
        }
        for (x, y) in a.weighted.iter().zip(&b.weighted) {
            assert!((x - y).abs() < 1e-10 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }

    #[test]
    fn a_bin_whose_pairs_one_deletion_removes_has_no_error() {
        // One pair, or pairs all touching one sub-volume: deleting it empties the bin.
        let pos = [
            [1.0, 1.0, 1.0],
            [2.0, 1.0, 1.0],
            [1.0, 2.5, 1.0],
            [8.0, 8.0, 8.0],
        ];
        let spins = [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ];
        let bins = Bins::log(0.5, 3.0, 1).unwrap();
        let r = spin_correlation(
            &pos,
            &spins,
            10.0,
            &bins,
            &ErrorEstimate::Jackknife { side: 2 },
        );
        assert_eq!(r[0].pairs, 3);
        assert!(r[0].eta.is_some());
        assert_eq!((r[0].eta_error, r[0].eta2_error), (None, None));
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
        for errors in [
            ErrorEstimate::Jackknife { side: 3 },
            ErrorEstimate::Bootstrap {
                samples: 20,
                seed: 3,
            },
        ] {
            let r = spin_correlation(&pos, &spins, 50.0, &bins, &errors);
            assert!(r.iter().map(|b| b.pairs).sum::<u64>() > 100);
            for b in r.iter().filter(|b| b.pairs > 0) {
                assert!((b.eta.unwrap() - 1.0).abs() < 1e-12);
                assert!((b.eta2.unwrap() - 2.0 / 3.0).abs() < 1e-12);
                if b.pairs > 5 {
                    assert!(b.eta_error.unwrap() < 1e-12, "{errors:?}");
                    assert!(b.eta2_error.unwrap() < 1e-12, "{errors:?}");
                }
            }
        }
    }

    #[test]
    fn error_estimates_read_and_write_their_method() {
        let e: ErrorEstimate =
            serde_json::from_str(r#"{"method": "bootstrap", "samples": 100, "seed": 7}"#).unwrap();
        assert_eq!(
            e,
            ErrorEstimate::Bootstrap {
                samples: 100,
                seed: 7
            }
        );
        let j = serde_json::to_string(&ErrorEstimate::default()).unwrap();
        assert_eq!(j, r#"{"method":"jackknife","side":4}"#);
        assert!(
            serde_json::from_str::<ErrorEstimate>(r#"{"method": "jackknife", "sides": 4}"#)
                .is_err()
        );
    }
}
