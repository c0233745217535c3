//! Periodic friends-of-friends (Davis, Efstathiou, Frenk & White 1985, ApJ 292, 371): two
//! particles closer than or equal to the linking length (minimum image) are friends; groups are
//! the connected components of the friendship graph.
//!
//! # The friendship rule, exactly
//! Positions are first wrapped into [0, L) with [`crate::periodic::wrap`]. For particles i and j
//! and each axis, δ = x_j − x_i is computed in f64 and replaced by its minimum image: δ − L if
//! δ > L/2, δ + L if δ < −L/2, δ otherwise. The particles are friends iff
//! `(δx·δx + δy·δy) + δz·δz <= ℓ·ℓ`, every operation in f64 in that order. The rule is symmetric
//! in i and j (negating δ negates every intermediate exactly), so the partition is a function of
//! the set of wrapped positions alone: the particle order, the thread count and the order in
//! which pairs are examined cannot change it.
//!
//! A rigid translation by t changes the wrapped coordinates by rounding unless the arithmetic is
//! exact. It is exact on a dyadic grid: if L, t and every coordinate are multiples of 2^−k and
//! smaller than 2^(52−k), then x + t, the wrap, δ and its minimum image are all exact, the same
//! δ values (up to sign) come out for every pair, and so do the groups.
//!
//! # The linking length
//! `Relative(b)` means b·L/N^(1/3). GADGET-4 instead takes the mean spacing from the particle
//! mass and the mean matter density, b·(m/ρ̄)^(1/3) with ρ̄ = Ω_m·3H0²/(8πG) in its internal
//! units and its own values of G and H0; that differs in the last digits (1.03e-8 shorter for
//! the 32³ test run, whose groups are the same either way). Pass `Absolute` to reproduce
//! another code's length to the bit.
//!
//! # Algorithm
//! - The box is cut into n³ coarse cubic cells at least ℓ wide (with a safety margin for
//!   rounding), so friends are at most one cell apart on each axis, and each unordered pair of
//!   neighbouring cells is visited once through 13 of the 26 neighbours. The cells are stored
//!   as n² columns (x, y) whose particles are sorted by z cell and, within a cell, by fine
//!   sub-cell: two stable counting passes put the particles into x slabs, then each slab into
//!   its columns, then each column is sorted by that key. Only the n² column offsets and the
//!   occupied cells are stored, so cells cost no memory where the box is empty. With ℓ = 0.2
//!   of the mean spacing most occupied cells hold a single particle, and a pair of such cells
//!   is one test.
//! - Normally (from about seven cells per side) the cells are less than 2ℓ/√3 wide, and each
//!   is split into 2³ fine cells whose diagonal is within ℓ: every pair inside a fine cell is
//!   friends, so a fine cell starts as one set, and two fine cells need at most one pair test to
//!   be joined — none once they are in the same set, and none when a table of the fine cells
//!   of two neighbouring cells says they are too far apart. This keeps dense halo cores, with
//!   hundreds of particles inside ℓ of each other, cheap. Every cell is first linked within
//!   itself, touching fine cells before farther ones, and the same order is used between two
//!   cells; a pair of cells that are each one set is done once they share a root.
//! - When ℓ is so large (few cells per side) or so small (the columns would need too much
//!   memory) that fine cells cannot be used, every candidate pair is tested.
//! - The sets form a lock-free disjoint-set forest over the sorted particles (atomic parent
//!   indices; a root is always linked under the smaller root, with path halving), so slabs of
//!   constant x are processed in parallel. Whatever the interleaving, the forest ends up with
//!   the same connected components.
//! - Output groups (at least `min_group` members) are sorted by size, largest first, ties by the
//!   smallest member ID; members by ID. All of that is defined in ID terms, so the output in IDs
//!   does not depend on the input order.
//!
//! Memory beyond the input: about 44 bytes per particle at the peak (a 32-byte sorted copy of
//! the wrapped positions with the input index and cell key, a 4-byte parent, and up to 9 bytes
//! per occupied cell), plus the output.

use std::ops::Range;
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicUsize, Ordering::Relaxed};

use rayon::prelude::*;
use thiserror::Error;

use crate::periodic;
use crate::progress::{Cancelled, Progress};

/// Invalid FoF input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FofError {
    /// A parameter or input is out of range; the message names it.
    #[error("invalid friends-of-friends input {field}: {detail}")]
    Invalid {
        /// Parameter name.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// Cancelled through the progress handle.
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

fn invalid(field: &'static str, detail: impl Into<String>) -> FofError {
    FofError::Invalid {
        field,
        detail: detail.into(),
    }
}

/// The linking length.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkingLength {
    /// b times the mean inter-particle spacing L/N^(1/3) (the paper: b = 0.2).
    Relative(f64),
    /// An absolute comoving length, Mpc/h.
    Absolute(f64),
}

/// Validated FoF parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FofParams {
    linking_length: LinkingLength,
    min_group: usize,
}

impl FofParams {
    /// Parameters with the given linking length; groups smaller than `min_group` (≥ 1) are not
    /// returned.
    ///
    /// # Errors
    /// A linking length that is not positive and finite, or `min_group` = 0.
    pub fn new(linking_length: LinkingLength, min_group: usize) -> Result<Self, FofError> {
        let (LinkingLength::Relative(v) | LinkingLength::Absolute(v)) = linking_length;
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(
                "linking_length",
                format!("{linking_length:?} is not a positive finite number"),
            ));
        }
        if min_group == 0 {
            return Err(invalid("min_group", "must be at least 1"));
        }
        Ok(Self {
            linking_length,
            min_group,
        })
    }

    /// The linking length asked for.
    pub fn linking_length(&self) -> LinkingLength {
        self.linking_length
    }

    /// The smallest group returned.
    pub fn min_group(&self) -> usize {
        self.min_group
    }

    /// The absolute linking length in Mpc/h for `n_particles` in a box of side `box_size`.
    ///
    /// `Relative(b)` gives `b * (box_size / c)` with c = N^(1/3), taken as the exact integer
    /// when N is a perfect cube (so 32³ particles give exactly L/32) and `f64::cbrt` otherwise.
    /// N = 0 gives infinity.
    pub fn absolute_length(&self, n_particles: usize, box_size: f64) -> f64 {
        match self.linking_length {
            LinkingLength::Absolute(l) => l,
            LinkingLength::Relative(b) => b * (box_size / cube_root(n_particles)),
        }
    }
}

/// N^(1/3), exact for perfect cubes.
fn cube_root(n: usize) -> f64 {
    let c = (n as f64).cbrt();
    let r = c.round();
    let ri = r as u128;
    if ri * ri * ri == n as u128 { r } else { c }
}

/// FoF groups in compressed form: group g's members are `members[offsets[g]..offsets[g + 1]]`,
/// as indices into the input arrays.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FofGroups {
    /// Start of each group in `members`, plus a final entry equal to `members.len()`.
    pub offsets: Vec<usize>,
    /// Particle indices, each group's sorted by particle ID.
    pub members: Vec<usize>,
}

impl FofGroups {
    /// Number of groups.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// Whether there are no groups.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Members of group `g` (indices into the input).
    ///
    /// # Panics
    /// If `g >= self.len()`.
    pub fn group(&self, g: usize) -> &[usize] {
        &self.members[self.offsets[g]..self.offsets[g + 1]]
    }
}

/// The friends-of-friends groups of `pos` (comoving, any values: they are wrapped into the box)
/// in a periodic box of side `box_size`. Groups of at least `params.min_group()` members are
/// returned sorted by size, largest first, ties broken by the smallest member ID; members of a
/// group sorted by ID. The result depends only on the set of (ID, position) pairs: not on their
/// order, the thread count, or a rigid periodic translation (exactly so when the translated
/// coordinates are exact, see the module documentation for the friendship rule). No particles
/// give no groups.
///
/// Reports stage `"fof"` to `progress` and stops with [`FofError::Cancelled`] when asked to.
///
/// # Errors
/// Mismatched `pos`/`ids` lengths, duplicate IDs, a non-positive box, non-finite positions, a
/// linking length of half the box or more, 2³² − 1 particles or more, or cancellation.
pub fn find_groups(
    pos: &[[f64; 3]],
    ids: &[u64],
    box_size: f64,
    params: &FofParams,
    progress: &dyn Progress,
) -> Result<FofGroups, FofError> {
    if pos.len() != ids.len() {
        return Err(invalid(
            "ids",
            format!("{} IDs for {} positions", ids.len(), pos.len()),
        ));
    }
    if !(box_size.is_finite() && box_size > 0.0) {
        return Err(invalid(
            "box_size",
            format!("{box_size} is not a positive finite length"),
        ));
    }
    let n_part = pos.len();
    if n_part >= u32::MAX as usize {
        return Err(invalid(
            "pos",
            format!("{n_part} particles; at most 2^32 - 2 are supported"),
        ));
    }
    if let Some(i) = pos
        .par_iter()
        .position_first(|p| !p.iter().all(|x| x.is_finite()))
    {
        return Err(invalid(
            "pos",
            format!("particle {i} has a non-finite position {:?}", pos[i]),
        ));
    }
    if n_part == 0 {
        return Ok(FofGroups {
            offsets: vec![0],
            members: Vec::new(),
        });
    }
    let ell = params.absolute_length(n_part, box_size);
    if !(ell.is_finite() && ell > 0.0 && ell < 0.5 * box_size) {
        return Err(invalid(
            "linking_length",
            format!("{ell} Mpc/h is not between 0 and half the box ({box_size} Mpc/h)"),
        ));
    }
    check_unique(ids)?;
    progress.report("fof", 0.0);
    progress.check()?;

    let grid = Grid::new(n_part, box_size, ell);
    let (parts, col_start) = sort_into_columns(pos, &grid);
    let cells = Cells::build(&parts, &col_start, &grid);
    drop(col_start);
    progress.report("fof", 0.1);
    progress.check()?;

    let forest = Forest::new(&parts, &cells, grid.one_set_per_cell);
    link_all(&parts, &cells, &grid, &forest, progress)?;
    drop(cells);
    let order: Vec<u32> = parts.par_iter().map(|p| p.index).collect();
    drop(parts);
    progress.check()?;

    let groups = collect_groups(forest, &order, ids, params.min_group());
    progress.report("fof", 1.0);
    Ok(groups)
}

/// Duplicate IDs would make the tie rule ambiguous. Dense ID ranges (the usual lattice IDs) are
/// checked with a bitmap of at most 8 bytes per particle; others by sorting a copy.
fn check_unique(ids: &[u64]) -> Result<(), FofError> {
    let (lo, hi) = ids
        .par_iter()
        .fold(|| (u64::MAX, 0), |(lo, hi), &v| (lo.min(v), hi.max(v)))
        .reduce(|| (u64::MAX, 0), |a, b| (a.0.min(b.0), a.1.max(b.1)));
    let range = u128::from(hi - lo) + 1;
    let duplicate = if range <= 64 * ids.len() as u128 {
        let bits: Vec<AtomicU64> = (0..range.div_ceil(64)).map(|_| AtomicU64::new(0)).collect();
        // Exactly one occurrence of a repeated ID sees its bit already set, so the set of IDs
        // reported (and its minimum) does not depend on the scheduling.
        ids.par_iter()
            .filter(|&&v| {
                let k = v - lo;
                let bit = 1u64 << (k % 64);
                bits[(k / 64) as usize].fetch_or(bit, Relaxed) & bit != 0
            })
            .min()
            .copied()
    } else {
        let mut sorted = ids.to_vec();
        sorted.par_sort_unstable();
        sorted.windows(2).find(|w| w[0] == w[1]).map(|w| w[0])
    };
    match duplicate {
        Some(id) => Err(invalid(
            "ids",
            format!("particle ID {id} appears more than once"),
        )),
        None => Ok(()),
    }
}

/// A particle in the sorted working copy: wrapped position, index into the input, and its
/// [`Grid::key`].
#[derive(Debug, Clone, Copy, Default)]
struct Particle {
    p: [f64; 3],
    index: u32,
    key: u32,
}

/// [`Grid::pairs`] flag: the two fine cells can hold a pair of friends.
const MAY_LINK: u8 = 1;
/// [`Grid::pairs`] flag: the two fine cells touch.
const TOUCH: u8 = 2;

/// Index into [`Grid::pairs`] of the coarse cell offset d ∈ {−1, 0, 1}³.
#[inline]
fn offset_index(d: [i64; 3]) -> usize {
    ((d[0] + 1) * 9 + (d[1] + 1) * 3 + (d[2] + 1)) as usize
}

/// The cell grid and the friendship rule.
#[derive(Debug)]
struct Grid {
    /// Coarse cells per side.
    n: usize,
    /// Fine cells per coarse cell and axis: 2, or 1 when the fine cells are not sets.
    f: usize,
    /// f·n / L: a coordinate times this, floored, is its fine cell index.
    scale: f64,
    box_size: f64,
    half_box: f64,
    ell2: f64,
    /// Every pair inside one fine cell is within ℓ.
    one_set_per_cell: bool,
    /// For each coarse offset ([`offset_index`]) and pair of sub-cells a, b (the three bits
    /// of [`Grid::key`]), at `[a * 8 + b]`: [`MAY_LINK`] and [`TOUCH`].
    pairs: Vec<[u8; 64]>,
}

impl Grid {
    fn new(n_part: usize, box_size: f64, ell: f64) -> Self {
        // Cell assignment and distances carry rounding errors of a few ulps of L; this margin
        // (far larger) keeps every cell-level shortcut below on the safe side of ℓ.
        let margin = 1e-6 * ell + 16.0 * f64::EPSILON * box_size;
        // The column offsets cost 4 bytes per column: keep them within a few bytes per particle.
        let max_n = ((4.0 * n_part as f64 + 65536.0).sqrt() as usize).clamp(1, 65535);
        // Coarse cells at least ℓ wide: friends are at most one cell apart on each axis.
        let n = ((box_size / (ell + margin)) as usize).clamp(1, max_n);
        let side = box_size / n as f64;
        // Halved, they make fine cells whose diagonal is within ℓ when they are less than
        // 2ℓ/√3 wide (true from about seven cells per side; three or more also keep the 26
        // neighbours of a cell distinct, which the pair table relies on).
        let one_set_per_cell = n >= 3 && 3f64.sqrt() * (0.5 * side) <= ell - margin;
        let f = if one_set_per_cell { 2 } else { 1 };
        // Fine cells whose gap (in fine cells, per axis, max(|o| − 1, 0)) is too wide cannot
        // hold friends.
        let reach = (ell + margin) / (side / f as f64);
        let bound = reach * reach;
        let bits = |s: usize| [(s >> 2) & 1, (s >> 1) & 1, s & 1].map(|b| b as i64);
        let mut pairs = vec![[0u8; 64]; 27];
        for (d, table) in pairs.iter_mut().enumerate() {
            let dd = [d / 9, d / 3 % 3, d % 3].map(|k| k as i64 - 1);
            for (ab, flags) in table.iter_mut().enumerate() {
                let (a, b) = (bits(ab / 8), bits(ab % 8));
                let o = [0, 1, 2].map(|k| f as i64 * dd[k] + b[k] - a[k]);
                let g2: f64 = o
                    .iter()
                    .map(|&o| ((o.abs() - 1).max(0) as f64).powi(2))
                    .sum();
                if g2 <= bound {
                    *flags |= MAY_LINK;
                }
                if o.iter().all(|o| o.abs() <= 1) {
                    *flags |= TOUCH;
                }
            }
        }
        Self {
            n,
            f,
            scale: (f * n) as f64 / box_size,
            box_size,
            half_box: 0.5 * box_size,
            ell2: ell * ell,
            one_set_per_cell,
            pairs,
        }
    }

    #[inline]
    fn fine(&self, x: f64) -> usize {
        // x ≥ 0, so the cast floors; x·scale can round up to f·n just below L.
        ((x * self.scale) as usize).min(self.f * self.n - 1)
    }

    /// The coarse cell index of a wrapped coordinate.
    #[inline]
    fn coarse(&self, x: f64) -> usize {
        self.fine(x) / self.f
    }

    /// The order within a column: the coarse z cell, then the fine sub-cell (x, y, z bits).
    #[inline]
    fn key(&self, p: &[f64; 3]) -> u32 {
        let g = p.map(|x| self.fine(x));
        let m = self.f - 1;
        ((g[2] / self.f) << 3 | (g[0] & m) << 2 | (g[1] & m) << 1 | (g[2] & m)) as u32
    }

    /// The friendship rule of the module documentation.
    #[inline]
    fn friends(&self, a: &[f64; 3], b: &[f64; 3]) -> bool {
        let image = |d: f64| {
            if d > self.half_box {
                d - self.box_size
            } else if d < -self.half_box {
                d + self.box_size
            } else {
                d
            }
        };
        let dx = image(b[0] - a[0]);
        let dy = image(b[1] - a[1]);
        let dz = image(b[2] - a[2]);
        (dx * dx + dy * dy) + dz * dz <= self.ell2
    }
}

/// Splits `s` into consecutive pieces of the given lengths.
fn split_lengths<T>(mut s: &mut [T], lengths: impl Iterator<Item = usize>) -> Vec<&mut [T]> {
    let mut out = Vec::new();
    for len in lengths {
        let (head, tail) = s.split_at_mut(len);
        out.push(head);
        s = tail;
    }
    out
}

/// How many ways to split the sequential-looking passes below: each task owns a contiguous range
/// of the destination and scans the whole (cheap, sequential) index array, writing only its own
/// range. That needs no locks and no unsafe code, and the result is the same for any split.
fn n_tasks() -> usize {
    rayon::current_num_threads().clamp(1, 16)
}

/// `k` of `parts` equal ranges of 0..len.
fn even_range(len: usize, k: usize, parts: usize) -> Range<usize> {
    len * k / parts..len * (k + 1) / parts
}

/// Sorts the particles into columns (x slowest), then each column by [`Grid::key`]. Returns the
/// particles and the n² + 1 column starts.
///
/// Two stable counting passes: first into x slabs (n destinations, so the scattered writes stay
/// within a few cache lines per slab and mostly hit the cache), then each slab on its own into
/// its columns, through a slab-sized scratch buffer that fits in the cache. A single pass
/// straight into the n² columns scatters over the whole working copy and was the cost of the
/// sort.
fn sort_into_columns(pos: &[[f64; 3]], grid: &Grid) -> (Vec<Particle>, Vec<u32>) {
    let n = grid.n;
    let n_col = n * n;
    // n ≤ 65535 (see `Grid::new`), so a slab index fits in 16 bits.
    let slab: Vec<u16> = pos
        .par_iter()
        .map(|p| grid.coarse(periodic::wrap(p[0], grid.box_size)) as u16)
        .collect();
    let counts = slab
        .par_chunks(1 << 16)
        .fold(
            || vec![0u32; n],
            |mut c, chunk| {
                for &s in chunk {
                    c[s as usize] += 1;
                }
                c
            },
        )
        .reduce(
            || vec![0u32; n],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        );
    let mut slab_start = vec![0u32; n + 1];
    for ix in 0..n {
        slab_start[ix + 1] = slab_start[ix] + counts[ix];
    }
    drop(counts);
    // Slab ranges holding about equal numbers of particles.
    let tasks = n_tasks();
    let bounds: Vec<usize> = (0..=tasks)
        .map(|k| {
            let target = (pos.len() * k / tasks) as u32;
            if k == tasks {
                n
            } else {
                slab_start.partition_point(|&s| s < target).min(n)
            }
        })
        .collect();
    // Written in parallel: first touching 32 bytes a particle costs as much as the scatter.
    let mut parts: Vec<Particle> = Vec::new();
    parts.par_extend(rayon::iter::repeat_n(Particle::default(), pos.len()));
    split_lengths(
        &mut parts,
        bounds
            .windows(2)
            .map(|w| (slab_start[w[1]] - slab_start[w[0]]) as usize),
    )
    .into_par_iter()
    .zip(bounds.par_windows(2))
    .for_each(|(dest, w)| {
        let (s0, s1) = (w[0], w[1]);
        let base = slab_start[s0];
        let mut next: Vec<u32> = slab_start[s0..s1].iter().map(|&s| s - base).collect();
        for (i, (&s, p)) in slab.iter().zip(pos).enumerate() {
            let s = s as usize;
            if (s0..s1).contains(&s) {
                let slot = &mut next[s - s0];
                let p = p.map(|x| periodic::wrap(x, grid.box_size));
                dest[*slot as usize] = Particle {
                    p,
                    index: i as u32,
                    key: grid.key(&p),
                };
                *slot += 1;
            }
        }
    });
    drop(slab);
    // Within each slab: column counts (into `start`, made cumulative below), a stable counting
    // pass through the scratch buffer, then each column by key.
    let mut start = vec![0u32; n_col + 1];
    let slabs = split_lengths(
        &mut parts,
        (0..n).map(|ix| (slab_start[ix + 1] - slab_start[ix]) as usize),
    );
    slabs
        .into_par_iter()
        .zip(start[1..].par_chunks_mut(n))
        .for_each_init(Vec::new, |scratch: &mut Vec<Particle>, (slab, counts)| {
            for q in slab.iter() {
                counts[grid.coarse(q.p[1])] += 1;
            }
            let mut next = Vec::with_capacity(n);
            let mut acc = 0u32;
            for &c in counts.iter() {
                next.push(acc);
                acc += c;
            }
            scratch.clear();
            scratch.resize(slab.len(), Particle::default());
            for q in slab.iter() {
                let slot = &mut next[grid.coarse(q.p[1])];
                scratch[*slot as usize] = *q;
                *slot += 1;
            }
            slab.copy_from_slice(scratch);
            let mut lo = 0usize;
            for &c in counts.iter() {
                let hi = lo + c as usize;
                slab[lo..hi].sort_unstable_by_key(|q| q.key);
                lo = hi;
            }
        });
    for c in 0..n_col {
        start[c + 1] += start[c];
    }
    (parts, start)
}

/// The occupied coarse cells: runs of equal z cell within each column. A cell's particles are
/// sorted by fine sub-cell.
#[derive(Debug)]
struct Cells {
    /// First particle of each cell, plus a final entry equal to the number of particles.
    start: Vec<u32>,
    /// z cell index of each cell.
    iz: Vec<u32>,
    /// First cell of each column, plus a final entry equal to the number of cells.
    column: Vec<u32>,
}

impl Cells {
    fn build(parts: &[Particle], col_start: &[u32], grid: &Grid) -> Self {
        let n = grid.n;
        // Calls f(first particle, z cell) for each cell of column c, in z order.
        let runs = |c: usize, f: &mut dyn FnMut(u32, u32)| {
            let mut last = u32::MAX;
            for k in col_start[c]..col_start[c + 1] {
                let iz = parts[k as usize].key >> 3;
                if iz != last {
                    f(k, iz);
                    last = iz;
                }
            }
        };
        let mut column = vec![0u32; n * n + 1];
        column[1..]
            .par_chunks_mut(n)
            .enumerate()
            .for_each(|(ix, counts)| {
                for (iy, count) in counts.iter_mut().enumerate() {
                    runs(ix * n + iy, &mut |_, _| *count += 1);
                }
            });
        for c in 0..n * n {
            column[c + 1] += column[c];
        }
        let n_cells = column[n * n] as usize;
        let mut start = vec![0u32; n_cells + 1];
        let mut iz = vec![0u32; n_cells];
        let slab_cells = |ix: usize| (column[(ix + 1) * n] - column[ix * n]) as usize;
        let starts = split_lengths(&mut start[..n_cells], (0..n).map(slab_cells));
        let izs = split_lengths(&mut iz, (0..n).map(slab_cells));
        starts
            .into_par_iter()
            .zip(izs)
            .enumerate()
            .for_each(|(ix, (s, z))| {
                let mut k = 0;
                for iy in 0..n {
                    runs(ix * n + iy, &mut |first, cell_z| {
                        s[k] = first;
                        z[k] = cell_z;
                        k += 1;
                    });
                }
            });
        start[n_cells] = parts.len() as u32;
        Self { start, iz, column }
    }

    #[inline]
    fn particles(&self, k: usize) -> Range<usize> {
        self.start[k] as usize..self.start[k + 1] as usize
    }

    #[inline]
    fn of_column(&self, c: usize) -> Range<usize> {
        self.column[c] as usize..self.column[c + 1] as usize
    }
}

/// A lock-free disjoint-set forest over the sorted particles.
///
/// Relaxed atomics suffice: a parent is only ever replaced by an ancestor (path halving) or, for
/// a root, by a smaller root (compare-and-swap), so every value any thread reads is a valid
/// ancestor, ancestry is permanent, and indices strictly decrease along a path (no cycles). A
/// union returns only once both sets share a root. The join at the end of the parallel loop
/// makes the final forest visible to the caller.
struct Forest {
    parent: Vec<AtomicU32>,
}

impl Forest {
    fn new(parts: &[Particle], cells: &Cells, one_set_per_cell: bool) -> Self {
        let parent: Vec<AtomicU32> = (0..parts.len() as u32).map(AtomicU32::new).collect();
        if one_set_per_cell {
            // Every pair in a fine cell is friends: start each as one set, rooted at its first
            // particle.
            (0..cells.iz.len()).into_par_iter().for_each(|k| {
                for run in fine_runs(parts, cells.particles(k)).iter() {
                    for p in &parent[run.start + 1..run.end] {
                        p.store(run.start as u32, Relaxed);
                    }
                }
            });
        }
        Self { parent }
    }

    #[inline]
    fn find(&self, mut x: u32) -> u32 {
        loop {
            let p = self.parent[x as usize].load(Relaxed);
            if p == x {
                return x;
            }
            let g = self.parent[p as usize].load(Relaxed);
            if g == p {
                return p;
            }
            self.parent[x as usize].store(g, Relaxed);
            x = g;
        }
    }

    #[inline]
    fn union(&self, a: u32, b: u32) {
        let (mut a, mut b) = (a, b);
        loop {
            a = self.find(a);
            b = self.find(b);
            if a == b {
                return;
            }
            let (hi, lo) = if a > b { (a, b) } else { (b, a) };
            if self.parent[hi as usize]
                .compare_exchange(hi, lo, Relaxed, Relaxed)
                .is_ok()
            {
                return;
            }
        }
    }

    /// Every particle's root: the smallest sorted index in its group.
    fn into_roots(self) -> Vec<u32> {
        (0..self.parent.len()).into_par_iter().for_each(|i| {
            let r = self.find(i as u32);
            self.parent[i].store(r, Relaxed);
        });
        self.parent.into_iter().map(AtomicU32::into_inner).collect()
    }
}

/// The fine cells of one coarse cell: runs of equal key, at most eight.
struct Runs {
    sub: [u8; 8],
    start: [u32; 9],
    len: usize,
}

impl Runs {
    fn get(&self, r: usize) -> Range<usize> {
        self.start[r] as usize..self.start[r + 1] as usize
    }

    fn iter(&self) -> impl Iterator<Item = Range<usize>> + '_ {
        (0..self.len).map(|r| self.get(r))
    }
}

#[inline]
fn fine_runs(parts: &[Particle], cell: Range<usize>) -> Runs {
    let mut runs = Runs {
        sub: [0; 8],
        start: [cell.end as u32; 9],
        len: 0,
    };
    let mut last = u32::MAX;
    for (i, q) in parts[cell.clone()].iter().enumerate() {
        if q.key != last {
            last = q.key;
            runs.sub[runs.len] = (q.key & 7) as u8;
            runs.start[runs.len] = (cell.start + i) as u32;
            runs.len += 1;
        }
    }
    runs.start[runs.len] = cell.end as u32;
    runs
}

fn link_all(
    parts: &[Particle],
    cells: &Cells,
    grid: &Grid,
    forest: &Forest,
    progress: &dyn Progress,
) -> Result<(), FofError> {
    let n = grid.n;
    let done = AtomicUsize::new(0);
    let report = || {
        let d = done.fetch_add(1, Relaxed) + 1;
        progress.report("fof", 0.1 + 0.8 * d as f64 / (2 * n) as f64);
    };
    // Every cell with itself first, then with its neighbours: in dense regions most pairs of
    // fine cells are then joined through the nearer ones before they are visited, and skipped.
    let whole: Vec<Vec<bool>> = (0..n)
        .into_par_iter()
        .map(|ix| {
            progress.check()?;
            let slab = cells.of_column(ix * n).start..cells.of_column(ix * n + n - 1).end;
            let whole = slab
                .map(|k| link_within(cells.particles(k), parts, grid, forest))
                .collect();
            report();
            Ok(whole)
        })
        .collect::<Result<_, Cancelled>>()?;
    let whole: Vec<bool> = whole.into_iter().flatten().collect();
    (0..n).into_par_iter().try_for_each(|ix| {
        progress.check()?;
        link_slab(ix, parts, cells, &whole, grid, forest);
        report();
        Ok::<(), Cancelled>(())
    })?;
    Ok(())
}

/// Column offsets (dx, dy) of the neighbour columns visited: with the cell above in its own
/// column and the cells at dz ∈ {−1, 0, 1} in these, 13 of the 26 neighbours, which see each
/// unordered pair of neighbouring cells once.
const COLUMNS: [(i64, i64); 4] = [(0, 1), (1, -1), (1, 0), (1, 1)];

/// Links every cell of slab `ix` with its forward neighbours. With fewer than three cells per
/// side neighbours coincide and some pairs are visited twice, or a cell with itself, which
/// changes nothing.
fn link_slab(
    ix: usize,
    parts: &[Particle],
    cells: &Cells,
    whole: &[bool],
    grid: &Grid,
    forest: &Forest,
) {
    let n = grid.n;
    let shift = |i: usize, d: i64| {
        let j = i as i64 + d;
        if (0..n as i64).contains(&j) {
            j as usize
        } else {
            j.rem_euclid(n as i64) as usize
        }
    };
    let link = |ka: usize, kb: usize, d: [i64; 3]| {
        link_between(
            (cells.particles(ka), whole[ka]),
            (cells.particles(kb), whole[kb]),
            offset_index(d),
            parts,
            grid,
            forest,
        );
    };
    for iy in 0..n {
        let own = cells.of_column(ix * n + iy);
        if own.is_empty() {
            continue;
        }
        let own_iz = &cells.iz[own.clone()];
        let (own_lo, own_hi) = (own_iz[0] as usize, own_iz[own_iz.len() - 1] as usize);
        for (k, &z) in own_iz.iter().enumerate() {
            let up = (z as usize + 1) % n;
            if up == z as usize {
                continue;
            }
            if own_iz.get(k + 1).is_some_and(|&u| u as usize == up) {
                link(own.start + k, own.start + k + 1, [0, 0, 1]);
            } else if up == 0 && own_iz[0] == 0 {
                link(own.start + k, own.start, [0, 0, 1]);
            }
        }
        for (dx, dy) in COLUMNS {
            let other = cells.of_column(shift(ix, dx) * n + shift(iy, dy));
            if other.is_empty() {
                continue;
            }
            let other_iz = &cells.iz[other.clone()];
            let len = other_iz.len();
            let (other_lo, other_hi) = (other_iz[0] as usize, other_iz[len - 1] as usize);
            // Nothing to do when the z extents are more than a cell apart (the usual case in
            // sparse regions), unless the own column reaches through z = 0 or z = L.
            if own_lo > 0 && own_hi + 1 < n && (other_hi + 1 < own_lo || other_lo > own_hi + 1) {
                continue;
            }
            // Own cells come in increasing z, so the window in `other` only moves forward;
            // with three or more cells per side the wrap through z = 0 or z = L adds the
            // other column's last or first cell.
            let mut first = 0;
            for (k, &z) in own_iz.iter().enumerate() {
                let (ka, z) = (own.start + k, i64::from(z));
                while first < len && i64::from(other_iz[first]) < z - 1 {
                    first += 1;
                }
                if first == len && own_hi + 1 < n {
                    break;
                }
                let mut kb = first;
                while kb < len && i64::from(other_iz[kb]) <= z + 1 {
                    link(ka, other.start + kb, [dx, dy, i64::from(other_iz[kb]) - z]);
                    kb += 1;
                }
                if n > 2 {
                    if z == 0 && other_hi == n - 1 {
                        link(ka, other.start + len - 1, [dx, dy, -1]);
                    }
                    if z as usize == n - 1 && other_lo == 0 {
                        link(ka, other.start, [dx, dy, 1]);
                    }
                }
            }
        }
    }
}

/// Links the friends within one coarse cell; returns whether it has become one set (which it
/// then stays).
fn link_within(a: Range<usize>, parts: &[Particle], grid: &Grid, forest: &Forest) -> bool {
    if !grid.one_set_per_cell {
        for i in a.clone() {
            for j in i + 1..a.end {
                if grid.friends(&parts[i].p, &parts[j].p) {
                    forest.union(i as u32, j as u32);
                }
            }
        }
        return false;
    }
    let runs = fine_runs(parts, a.clone());
    if runs.len < 2 {
        return true;
    }
    let table = &grid.pairs[offset_index([0, 0, 0])];
    let mut later = Vec::new();
    for (x, ra) in runs.iter().enumerate() {
        for (y, rb) in runs.iter().enumerate().skip(x + 1) {
            let flags = table[usize::from(runs.sub[x]) * 8 + usize::from(runs.sub[y])];
            if flags & TOUCH != 0 {
                link_sets(ra.clone(), rb, parts, grid, forest);
            } else if flags & MAY_LINK != 0 {
                later.push((ra.clone(), rb));
            }
        }
    }
    for (ra, rb) in later {
        link_sets(ra, rb, parts, grid, forest);
    }
    let root = forest.find(a.start as u32);
    runs.iter().all(|r| forest.find(r.start as u32) == root)
}

/// Links the friends between two neighbouring coarse cells, `b` at offset `d`
/// ([`offset_index`]) from `a`, each given with whether it is known to be one set.
#[inline]
fn link_between(
    (a, a_whole): (Range<usize>, bool),
    (b, b_whole): (Range<usize>, bool),
    d: usize,
    parts: &[Particle],
    grid: &Grid,
    forest: &Forest,
) {
    // Few pairs (most cells hold one particle): test them all.
    if !grid.one_set_per_cell || a.len() * b.len() <= 4 {
        for i in a {
            for j in b.clone() {
                if grid.friends(&parts[i].p, &parts[j].p) {
                    forest.union(i as u32, j as u32);
                }
            }
        }
        return;
    }
    // Two cells that are each one set (the rule in dense regions) need one friendly pair
    // between any of their fine cells, and none once they share a root.
    let both_whole = a_whole && b_whole;
    if both_whole && forest.find(a.start as u32) == forest.find(b.start as u32) {
        return;
    }
    let (runs_a, runs_b) = (fine_runs(parts, a), fine_runs(parts, b));
    let table = &grid.pairs[d];
    let mut later = [(0u8, 0u8); 64];
    let mut n_later = 0;
    for (x, ra) in runs_a.iter().enumerate() {
        let row = &table[usize::from(runs_a.sub[x]) * 8..][..8];
        for (y, rb) in runs_b.iter().enumerate() {
            let flags = row[usize::from(runs_b.sub[y])];
            if flags & TOUCH != 0 {
                if link_sets(ra.clone(), rb, parts, grid, forest) && both_whole {
                    return;
                }
            } else if flags & MAY_LINK != 0 {
                later[n_later] = (x as u8, y as u8);
                n_later += 1;
            }
        }
    }
    for &(x, y) in &later[..n_later] {
        let ra = runs_a.get(usize::from(x));
        let rb = runs_b.get(usize::from(y));
        if link_sets(ra, rb, parts, grid, forest) && both_whole {
            return;
        }
    }
}

/// Joins two fine cells, each one set, if they hold a pair of friends; returns whether they
/// are joined.
#[inline]
fn link_sets(
    a: Range<usize>,
    b: Range<usize>,
    parts: &[Particle],
    grid: &Grid,
    forest: &Forest,
) -> bool {
    // One friendly pair joins them, and none is needed once they share a root. The root test
    // costs two finds, so skip it for tiny cells.
    if a.len() * b.len() > 4 && forest.find(a.start as u32) == forest.find(b.start as u32) {
        return true;
    }
    for i in a {
        for j in b.clone() {
            if grid.friends(&parts[i].p, &parts[j].p) {
                forest.union(i as u32, j as u32);
                return true;
            }
        }
    }
    false
}

/// Consecutive ranges of groups (given by their `offsets`) holding about equal numbers of
/// members, so that per-group work can be spread without a slice per group.
fn group_chunks(offsets: &[usize], pieces: usize) -> Vec<Range<usize>> {
    let n_groups = offsets.len() - 1;
    let total = offsets[n_groups];
    let mut bounds: Vec<usize> = (0..=pieces)
        .map(|k| {
            offsets
                .partition_point(|&o| o < total * k / pieces)
                .min(n_groups)
        })
        .collect();
    bounds[pieces] = n_groups;
    bounds.dedup();
    bounds.windows(2).map(|w| w[0]..w[1]).collect()
}

/// Groups of at least `min_group` in output order, members as input indices sorted by ID.
fn collect_groups(forest: Forest, order: &[u32], ids: &[u64], min_group: usize) -> FofGroups {
    const NONE: u32 = u32::MAX;
    let root = forest.into_roots();
    let n = root.len();
    let tasks = n_tasks();
    let ranges: Vec<Range<usize>> = (0..tasks).map(|k| even_range(n, k, tasks)).collect();
    // Per root range: size of each root's group, then (in place) the group's slot within the
    // range, or NONE; and the sizes of the range's selected groups, in root order.
    let mut slot = vec![0u32; n];
    let sizes: Vec<Vec<u32>> = split_lengths(&mut slot, ranges.iter().map(|r| r.len()))
        .into_par_iter()
        .zip(&ranges)
        .map(|(slot, range)| {
            for &r in &root {
                if range.contains(&(r as usize)) {
                    slot[r as usize - range.start] += 1;
                }
            }
            let mut sizes = Vec::new();
            for (k, s) in slot.iter_mut().enumerate() {
                if root[range.start + k] as usize == range.start + k && *s as usize >= min_group {
                    let size = *s;
                    *s = sizes.len() as u32;
                    sizes.push(size);
                } else {
                    *s = NONE;
                }
            }
            sizes
        })
        .collect();
    // Members in root order, each group's sorted by ID.
    let mut start = vec![0usize];
    for &s in sizes.iter().flatten() {
        start.push(start[start.len() - 1] + s as usize);
    }
    let first_group: Vec<usize> = sizes
        .iter()
        .scan(0, |g, s| {
            let first = *g;
            *g += s.len();
            Some(first)
        })
        .collect();
    // (ID, input index) pairs: looking each ID up once here is much cheaper than in every
    // comparison of the sort below.
    let mut by_root = vec![(0u64, 0u32); start[start.len() - 1]];
    let range_len = |k: usize| start[first_group[k] + sizes[k].len()] - start[first_group[k]];
    split_lengths(&mut by_root, (0..tasks).map(range_len))
        .into_par_iter()
        .enumerate()
        .for_each(|(k, dest)| {
            let (range, g0) = (&ranges[k], first_group[k]);
            let mut next: Vec<usize> = (0..sizes[k].len())
                .map(|g| start[g0 + g] - start[g0])
                .collect();
            for (i, &r) in root.iter().enumerate() {
                if range.contains(&(r as usize)) {
                    let g = slot[r as usize];
                    if g != NONE {
                        let c = &mut next[g as usize];
                        let m = order[i];
                        dest[*c] = (ids[m as usize], m);
                        *c += 1;
                    }
                }
            }
        });
    drop((root, slot));
    let chunks = group_chunks(&start, 4 * tasks);
    split_lengths(
        &mut by_root,
        chunks.iter().map(|c| start[c.end] - start[c.start]),
    )
    .into_par_iter()
    .zip(&chunks)
    .for_each(|(dest, c)| {
        let base = start[c.start];
        for g in c.clone() {
            // IDs are unique, so this order is total.
            dest[start[g] - base..start[g + 1] - base].sort_unstable();
        }
    });
    // Output order: size descending, then smallest ID (each group's first member).
    let n_groups = start.len() - 1;
    let mut rank: Vec<usize> = (0..n_groups).collect();
    rank.par_sort_unstable_by_key(|&g| {
        (
            std::cmp::Reverse(start[g + 1] - start[g]),
            by_root[start[g]].0,
        )
    });
    let mut offsets = Vec::with_capacity(n_groups + 1);
    offsets.push(0usize);
    for &g in &rank {
        offsets.push(offsets[offsets.len() - 1] + start[g + 1] - start[g]);
    }
    let mut members = vec![0usize; by_root.len()];
    let chunks = group_chunks(&offsets, 4 * tasks);
    split_lengths(
        &mut members,
        chunks.iter().map(|c| offsets[c.end] - offsets[c.start]),
    )
    .into_par_iter()
    .zip(&chunks)
    .for_each(|(dest, c)| {
        let base = offsets[c.start];
        for k in c.clone() {
            let g = rank[k];
            for (d, &(_, m)) in dest[offsets[k] - base..offsets[k + 1] - base]
                .iter_mut()
                .zip(&by_root[start[g]..start[g + 1]])
            {
                *d = m as usize;
            }
        }
    });
    FofGroups { offsets, members }
}
