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
//! - The box is cut into n³ cubic cells of side s = L/n, stored as n² columns (x, y) whose
//!   particles are sorted by z; a cell is a run of one column. Two stable counting passes put
//!   the particles into x slabs, then each slab into its columns, then each column is sorted
//!   by z. Only the n² column offsets and the occupied cells are stored, so fine cells cost no
//!   memory where the box is empty.
//! - Normally s ≤ ℓ/√3 (with a safety margin for rounding): every pair inside one cell is within
//!   ℓ, so a cell starts as one set, and two cells need at most one pair test to be joined —
//!   none once they are already in the same set. This keeps dense halo cores, with hundreds of
//!   particles inside ℓ of each other, cheap. Cells up to two apart on each axis can hold
//!   friends; each unordered pair of cells is visited once (a half stencil of 62 offsets), the
//!   nearest offsets for the whole box first, so that by the time the far ones are visited most
//!   pairs of cells in dense regions are already joined and skipped. Columns averaging at most
//!   two particles per cell (the bulk of them) instead visit all their offsets in the first
//!   phase, one walk per neighbour column.
//! - When ℓ is so small that cells of side ℓ/√3 would need too many columns, cells are made at
//!   least ℓ wide instead and every candidate pair is tested.
//! - The sets form a lock-free disjoint-set forest over the sorted particles (atomic parent
//!   indices; a root is always linked under the smaller root, with path halving), so slabs of
//!   constant x are processed in parallel. Whatever the interleaving, the forest ends up with
//!   the same connected components.
//! - Output groups (at least `min_group` members) are sorted by size, largest first, ties by the
//!   smallest member ID; members by ID. All of that is defined in ID terms, so the output in IDs
//!   does not depend on the input order.
//!
//! Memory beyond the input: about 44 bytes per particle at the peak (a 32-byte sorted copy of
//! the wrapped positions with the input index, a 4-byte parent, and up to 8 bytes per occupied
//! cell), plus the output.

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

    let forest = Forest::new(n_part, &cells, grid.one_set_per_cell);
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

/// A particle in the sorted working copy: wrapped position and index into the input.
#[derive(Debug, Clone, Copy, Default)]
struct Particle {
    p: [f64; 3],
    index: u32,
}

/// One stencil entry: the column offset (dx, dy) and the range of z offsets.
#[derive(Debug, Clone, Copy)]
struct Offset {
    dx: i64,
    dy: i64,
    dz: (i64, i64),
}

/// The cell grid and the friendship rule.
#[derive(Debug)]
struct Grid {
    /// Cells per side.
    n: usize,
    /// n / L: a coordinate times this, floored, is its cell index.
    scale: f64,
    box_size: f64,
    half_box: f64,
    ell2: f64,
    /// Every pair inside one cell is within ℓ.
    one_set_per_cell: bool,
    /// Half stencils: near cells first (all offsets ≤ 1), then the rest.
    phases: [Vec<Offset>; 2],
    /// The same half stencil in one phase, one entry per column offset.
    merged: Vec<Offset>,
}

impl Grid {
    fn new(n_part: usize, box_size: f64, ell: f64) -> Self {
        // Cell assignment and distances carry rounding errors of a few ulps of L; this margin
        // (far larger) keeps both cell-level shortcuts below on the safe side of ℓ.
        let margin = 1e-6 * ell + 16.0 * f64::EPSILON * box_size;
        // The column offsets cost 4 bytes per column: keep them within a few bytes per particle.
        let max_n = ((4.0 * n_part as f64 + 65536.0).sqrt() as usize).clamp(1, 65535);
        let fine = if ell > margin {
            (3f64.sqrt() * box_size / (ell - margin)).ceil()
        } else {
            f64::INFINITY
        };
        let (n, one_set_per_cell) = if fine <= max_n as f64 {
            (fine as usize, true)
        } else {
            (
                ((box_size / (ell + margin)) as usize).clamp(1, max_n),
                false,
            )
        };
        let side = box_size / n as f64;
        // Cells whose gap (in cells, per axis, max(|d| − 1, 0)) is too wide cannot hold friends.
        let reach = (ell + margin) / side;
        let bound = reach * reach;
        let r = 1 + reach.floor() as i64;
        let gap = |d: i64| (d.abs() - 1).max(0) as f64;
        let mut phases = [Vec::new(), Vec::new()];
        let mut merged = Vec::new();
        for dx in 0..=r {
            for dy in -r..=r {
                if dx == 0 && dy < 0 {
                    continue;
                }
                let g2 = gap(dx).powi(2) + gap(dy).powi(2);
                if g2 > bound {
                    continue;
                }
                let m = (0..=r)
                    .rev()
                    .find(|&k| g2 + gap(k).powi(2) <= bound)
                    .unwrap_or(0);
                let near_column = dx <= 1 && dy.abs() <= 1;
                // The self column (0, 0) only looks upwards in z: each unordered pair once.
                let lo = if dx == 0 && dy == 0 { 1 } else { -m };
                if lo <= m {
                    merged.push(Offset {
                        dx,
                        dy,
                        dz: (lo, m),
                    });
                }
                let near = (lo.max(-1), m.min(1));
                if near_column && near.0 <= near.1 {
                    phases[0].push(Offset { dx, dy, dz: near });
                }
                if near_column {
                    if m >= 2 {
                        if lo < 0 {
                            phases[1].push(Offset {
                                dx,
                                dy,
                                dz: (-m, -2),
                            });
                        }
                        phases[1].push(Offset { dx, dy, dz: (2, m) });
                    }
                } else if lo <= m {
                    phases[1].push(Offset {
                        dx,
                        dy,
                        dz: (lo, m),
                    });
                }
            }
        }
        Self {
            n,
            scale: n as f64 / box_size,
            box_size,
            half_box: 0.5 * box_size,
            ell2: ell * ell,
            one_set_per_cell,
            phases,
            merged,
        }
    }

    #[inline]
    fn cell(&self, x: f64) -> usize {
        // x ≥ 0, so the cast floors; x·scale can round up to n just below L.
        ((x * self.scale) as usize).min(self.n - 1)
    }

    #[inline]
    fn wrap(&self, x: f64) -> f64 {
        if (0.0..self.box_size).contains(&x) {
            x
        } else {
            periodic::wrap(x, self.box_size)
        }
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

/// Sorts the particles into columns (x slowest), then each column by z. Returns the particles
/// and the n² + 1 column starts.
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
        .map(|p| grid.cell(grid.wrap(p[0])) as u16)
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
    let mut parts = vec![Particle::default(); pos.len()];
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
                dest[*slot as usize] = Particle {
                    p: p.map(|x| grid.wrap(x)),
                    index: i as u32,
                };
                *slot += 1;
            }
        }
    });
    drop(slab);
    // Within each slab: column counts (into `start`, made cumulative below), a stable counting
    // pass through the scratch buffer, then each column by z.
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
                counts[grid.cell(q.p[1])] += 1;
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
                let slot = &mut next[grid.cell(q.p[1])];
                scratch[*slot as usize] = *q;
                *slot += 1;
            }
            slab.copy_from_slice(scratch);
            let mut lo = 0usize;
            for &c in counts.iter() {
                let hi = lo + c as usize;
                slab[lo..hi].sort_unstable_by(|a, b| a.p[2].total_cmp(&b.p[2]));
                lo = hi;
            }
        });
    for c in 0..n_col {
        start[c + 1] += start[c];
    }
    (parts, start)
}

/// The occupied cells: runs of equal z cell within each column.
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
                let iz = grid.cell(parts[k as usize].p[2]) as u32;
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
    fn new(n: usize, cells: &Cells, one_set_per_cell: bool) -> Self {
        let parent: Vec<AtomicU32> = (0..n as u32).map(AtomicU32::new).collect();
        if one_set_per_cell {
            // Every pair in a cell is friends: start each cell as one set, rooted at its first
            // particle.
            (0..cells.iz.len()).into_par_iter().for_each(|k| {
                let r = cells.particles(k);
                for p in &parent[r.start + 1..r.end] {
                    p.store(r.start as u32, Relaxed);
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

fn link_all(
    parts: &[Particle],
    cells: &Cells,
    grid: &Grid,
    forest: &Forest,
    progress: &dyn Progress,
) -> Result<(), FofError> {
    let n = grid.n;
    let done = AtomicUsize::new(0);
    // Columns of cells with about one or two particles (most columns: cells are far smaller
    // than the mean spacing) gain little from the near-first order, which saves tests between
    // populous cells, so they walk each neighbour column once, in the first phase, instead of
    // paying the walk twice.
    let passes: [(&[Offset], &[Offset]); 2] =
        [(&grid.merged, &grid.phases[0]), (&[], &grid.phases[1])];
    for (sparse, dense) in passes {
        if sparse.is_empty() && dense.is_empty() {
            continue;
        }
        (0..n).into_par_iter().try_for_each(|ix| {
            progress.check()?;
            link_slab(ix, sparse, dense, parts, cells, grid, forest);
            let d = done.fetch_add(1, Relaxed) + 1;
            progress.report("fof", 0.1 + 0.8 * d as f64 / (2 * n) as f64);
            Ok::<(), Cancelled>(())
        })?;
    }
    Ok(())
}

/// Links every cell of slab `ix` with its neighbours at the given offsets: `sparse` for columns
/// whose cells all hold one particle, `dense` for the others.
fn link_slab(
    ix: usize,
    sparse: &[Offset],
    dense: &[Offset],
    parts: &[Particle],
    cells: &Cells,
    grid: &Grid,
    forest: &Forest,
) {
    let n = grid.n as i64;
    let pair = |a: Range<usize>, b: Range<usize>| {
        if grid.one_set_per_cell {
            // Each cell is one set: one friendly pair joins them, and none is needed once they
            // share a root. The root test costs two finds, so skip it for tiny cells.
            if a.len() * b.len() > 4 && forest.find(a.start as u32) == forest.find(b.start as u32) {
                return;
            }
            for i in a {
                for j in b.clone() {
                    if grid.friends(&parts[i].p, &parts[j].p) {
                        forest.union(i as u32, j as u32);
                        return;
                    }
                }
            }
        } else {
            for i in a {
                for j in b.clone() {
                    if grid.friends(&parts[i].p, &parts[j].p) {
                        forest.union(i as u32, j as u32);
                    }
                }
            }
        }
    };
    // (i + d) mod n for |d| ≤ 2 without a division, but correct for any n ≥ 1.
    let shift = |i: usize, d: i64| {
        let j = i as i64 + d;
        if (0..n).contains(&j) {
            j as usize
        } else {
            j.rem_euclid(n) as usize
        }
    };
    for iy in 0..grid.n {
        let own = cells.of_column(ix * grid.n + iy);
        if own.is_empty() {
            continue;
        }
        if !grid.one_set_per_cell {
            for ka in own.clone() {
                let r = cells.particles(ka);
                for i in r.clone() {
                    for j in i + 1..r.end {
                        if grid.friends(&parts[i].p, &parts[j].p) {
                            forest.union(i as u32, j as u32);
                        }
                    }
                }
            }
        }
        let singles = (cells.start[own.end] - cells.start[own.start]) as usize <= 2 * own.len();
        let offsets = if singles { sparse } else { dense };
        for o in offsets {
            let jx = shift(ix, o.dx);
            let jy = shift(iy, o.dy);
            let other = cells.of_column(jx * grid.n + jy);
            if other.is_empty() {
                continue;
            }
            let other_iz = &cells.iz[other.clone()];
            let len = other_iz.len();
            // Nothing to do when no window can reach the other column's z extent (the usual case
            // in sparse regions); windows that wrap through z = 0 or L are left to the scan.
            let (lo, hi) = (
                i64::from(cells.iz[own.start]) + o.dz.0,
                i64::from(cells.iz[own.end - 1]) + o.dz.1,
            );
            if lo >= 0
                && hi < n
                && (i64::from(other_iz[len - 1]) < lo || i64::from(other_iz[0]) > hi)
            {
                continue;
            }
            let visit = |a: &Range<usize>, kb: usize| {
                pair(a.clone(), cells.particles(other.start + kb));
            };
            // Cells of `own` come in increasing z, so the start of the window in `other` only
            // moves forward; the parts that wrap through z = 0 or z = L are scanned from the
            // column's ends, and only for the few cells within reach of them. Once the window
            // has passed the other column's last cell, only a wrap through z = L can still
            // find cells, and only if the own column reaches that far.
            let wraps_high = i64::from(cells.iz[own.end - 1]) + o.dz.1 >= n;
            let mut first = 0;
            for ka in own.clone() {
                let z = i64::from(cells.iz[ka]);
                let (lo, hi) = (z + o.dz.0, z + o.dz.1);
                let a = cells.particles(ka);
                if hi - lo + 1 >= n {
                    (0..len).for_each(|kb| visit(&a, kb));
                    continue;
                }
                while first < len && i64::from(other_iz[first]) < lo {
                    first += 1;
                }
                if first == len && lo >= 0 && !wraps_high {
                    break;
                }
                let mut kb = first;
                while kb < len && i64::from(other_iz[kb]) <= hi {
                    visit(&a, kb);
                    kb += 1;
                }
                if lo < 0 {
                    let mut kb = len;
                    while kb > 0 && i64::from(other_iz[kb - 1]) >= lo + n {
                        kb -= 1;
                        visit(&a, kb);
                    }
                }
                if hi >= n {
                    let mut kb = 0;
                    while kb < len && i64::from(other_iz[kb]) <= hi - n {
                        visit(&a, kb);
                        kb += 1;
                    }
                }
            }
        }
    }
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
