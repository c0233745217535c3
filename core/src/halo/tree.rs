//! A Barnes–Hut octree (Barnes & Hut 1986, Nature 324, 446) for the Plummer-softened
//! gravitational potential of a particle set, used for the initial potentials of large haloes
//! in the unbinding of §3 of Porciani, Dekel & Hoffman (2002).
//!
//! # What is computed
//! For every particle i the softened sum over all *other* particles,
//!
//! ψ_i = −G Σ_{j≠i} m_j / sqrt(|x_i − x_j|² + ε²),
//!
//! in whatever length unit the positions and ε share (the unbinding passes comoving Mpc/h and
//! divides by a afterwards), with G = [`crate::units::G`].
//!
//! # The approximation
//! The tree is a cubic octree over the particles' bounding cube; a cell with more than
//! [`LEAF_SIZE`] particles is split into its non-empty octants (down to a depth of
//! [`MAX_DEPTH`], so coincident particles end in one leaf). Each cell stores its mass M, centre
//! of mass c and second moment S = Σ m (x − c)(x − c)ᵀ. The walk is done once per leaf for all
//! of its particles (Barnes 1990): a cell of side s is used whole when
//!
//! s < θ·d,  d = the distance from its centre of mass to the leaf's bounding box,
//!
//! (so the criterion holds for every target in the leaf, with d no larger than each target's
//! own distance), and the cell is not the leaf or one of its ancestors. It then contributes the
//! Plummer kernel expanded to second order about c, at offset r = x − c,
//!
//! −G [M/D + ½ (3 rᵀS r / D⁵ − tr S / D³)],  D² = |r|² + ε²,
//!
//! the exact Taylor expansion of the *softened* kernel (so tr S does not drop out as it would for
//! a Newtonian quadrupole); the dipole vanishes about the centre of mass. Otherwise the cell is
//! opened; leaves are summed directly. θ = 0 sums everything directly. Measured against direct
//! summation (`core/tests/science/unbind.rs`) on uniform and clustered sets, the relative RMS error of ψ
//! is ≈ 1.5e-4 at θ = 0.7, ≈ 4e-5 at θ = 0.5 (largest single error 2e-4) and ≈ 6e-6 at θ = 0.3.
//!
//! Each target's terms are added in an order fixed by the tree alone, so the result does not
//! depend on the number of threads.

use std::sync::atomic::{AtomicUsize, Ordering};

use multiversion::multiversion;
use rayon::prelude::*;
use thiserror::Error;

use crate::progress::{Cancelled, NoProgress, Progress};
use crate::units::G;

/// Cells with at most this many particles are leaves.
pub const LEAF_SIZE: usize = 16;

/// Cells at this depth are leaves whatever their population (coincident particles).
pub const MAX_DEPTH: usize = 64;

/// Leaves evaluated per parallel task; also the granularity of progress reports.
const LEAF_CHUNK: usize = 64;

/// Invalid tree input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TreeError {
    /// A parameter or input is out of range; the message names it.
    #[error("invalid potential-tree input {field}: {detail}")]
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

fn invalid(field: &'static str, detail: String) -> TreeError {
    TreeError::Invalid { field, detail }
}

/// One cubic cell.
#[derive(Debug, Clone)]
struct Node {
    /// Centre of mass.
    com: [f64; 3],
    /// Total mass.
    mass: f64,
    /// Second moment about the centre of mass: xx, yy, zz, xy, xz, yz.
    second: [f64; 6],
    /// Side length of the cell.
    side: f64,
    /// Bounding box of the cell's particles.
    lo: [f64; 3],
    hi: [f64; 3],
    /// The cell's particles are tree positions `start..end`.
    start: u32,
    end: u32,
    /// Children are nodes `first_child..first_child + n_children` (none for a leaf).
    first_child: u32,
    n_children: u8,
}

/// A Barnes–Hut octree over a particle set, ready to evaluate the softened potential at each
/// particle (see the module documentation).
#[derive(Debug, Clone)]
pub struct PotentialTree {
    /// Positions and masses in tree order (cells own contiguous ranges).
    pos: Vec<[f64; 3]>,
    mass: Vec<f64>,
    /// `order[t]` is the input index of tree position t.
    order: Vec<usize>,
    nodes: Vec<Node>,
    /// Leaf nodes in depth-first order: their particle ranges tile `0..N` in order.
    leaves: Vec<u32>,
    softening: f64,
}

/// Checks lengths and that positions are finite, masses finite and non-negative, softening
/// finite and positive.
pub(crate) fn validate_particles(
    pos: &[[f64; 3]],
    mass: &[f64],
    softening: f64,
) -> Result<(), TreeError> {
    if pos.len() != mass.len() {
        return Err(invalid(
            "mass",
            format!("{} masses for {} positions", mass.len(), pos.len()),
        ));
    }
    if u32::try_from(pos.len()).is_err() {
        return Err(invalid(
            "pos",
            format!("{} particles exceed the tree's 32-bit indices", pos.len()),
        ));
    }
    if let Some(i) = pos.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
        return Err(invalid(
            "pos",
            format!("position {i} = {:?} is not finite", pos[i]),
        ));
    }
    if let Some(i) = mass.iter().position(|m| !(m.is_finite() && *m >= 0.0)) {
        return Err(invalid(
            "mass",
            format!("mass {i} = {} is not a non-negative number", mass[i]),
        ));
    }
    if !(softening.is_finite() && softening > 0.0) {
        return Err(invalid(
            "softening",
            format!("{softening} is not a positive number"),
        ));
    }
    Ok(())
}

fn validate_angle(opening_angle: f64) -> Result<(), TreeError> {
    if opening_angle.is_finite() && opening_angle >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            "opening_angle",
            format!("{opening_angle} is not a non-negative number"),
        ))
    }
}

impl PotentialTree {
    /// Builds the tree over `pos` with masses `mass` and comoving Plummer softening `softening`
    /// (same length unit as `pos`).
    ///
    /// # Errors
    /// [`TreeError::Invalid`] for mismatched lengths, non-finite positions, negative or
    /// non-finite masses, a softening that is not positive and finite, or more than 2³² − 1
    /// particles.
    pub fn new(pos: &[[f64; 3]], mass: &[f64], softening: f64) -> Result<Self, TreeError> {
        validate_particles(pos, mass, softening)?;
        let mut tree = PotentialTree {
            pos: Vec::new(),
            mass: Vec::new(),
            order: (0..pos.len()).collect(),
            nodes: Vec::new(),
            leaves: Vec::new(),
            softening,
        };
        if pos.is_empty() {
            return Ok(tree);
        }
        let mut lo = pos[0];
        let mut hi = pos[0];
        for p in pos {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        let centre = [0, 1, 2].map(|d| 0.5 * (lo[d] + hi[d]));
        let extent = (0..3).map(|d| hi[d] - lo[d]).fold(0.0, f64::max);
        // A little slack so that the extreme particles fall strictly inside; any positive side
        // will do for a set of coincident particles.
        let side = if extent > 0.0 {
            extent * (1.0 + 1e-9)
        } else {
            1.0
        };
        tree.nodes.push(Node {
            com: centre,
            mass: 0.0,
            second: [0.0; 6],
            side,
            lo: centre,
            hi: centre,
            start: 0,
            end: pos.len() as u32,
            first_child: 0,
            n_children: 0,
        });
        let mut order = std::mem::take(&mut tree.order);
        tree.split(0, centre, 0, pos, mass, &mut order);
        tree.pos = order.iter().map(|&i| pos[i]).collect();
        tree.mass = order.iter().map(|&i| mass[i]).collect();
        tree.order = order;
        Ok(tree)
    }

    /// Computes the moments of node `n` and splits it if it is too populous.
    fn split(
        &mut self,
        n: usize,
        centre: [f64; 3],
        depth: usize,
        pos: &[[f64; 3]],
        mass: &[f64],
        order: &mut [usize],
    ) {
        let range = self.nodes[n].start as usize..self.nodes[n].end as usize;
        let items = &order[range.clone()];
        let (m, com, second) = moments(items, pos, mass, centre);
        let mut lo = pos[items[0]];
        let mut hi = lo;
        for &i in items {
            for d in 0..3 {
                lo[d] = lo[d].min(pos[i][d]);
                hi[d] = hi[d].max(pos[i][d]);
            }
        }
        {
            let node = &mut self.nodes[n];
            node.mass = m;
            node.com = com;
            node.second = second;
            node.lo = lo;
            node.hi = hi;
        }
        if range.len() <= LEAF_SIZE || depth >= MAX_DEPTH {
            self.leaves.push(n as u32);
            return;
        }
        let octant = |i: usize| {
            let p = pos[i];
            usize::from(p[0] >= centre[0])
                | usize::from(p[1] >= centre[1]) << 1
                | usize::from(p[2] >= centre[2]) << 2
        };
        let items = &mut order[range.clone()];
        // Stable, so the tree (and every sum over it) is a function of the input alone.
        items.sort_by_key(|&i| octant(i));
        let mut bounds = [0usize; 9];
        for &i in items.iter() {
            bounds[octant(i) + 1] += 1;
        }
        for k in 0..8 {
            bounds[k + 1] += bounds[k];
        }
        let side = self.nodes[n].side;
        let first_child = self.nodes.len();
        let mut children = Vec::with_capacity(8);
        for k in 0..8 {
            if bounds[k + 1] > bounds[k] {
                let child_centre = [0, 1, 2].map(|d| {
                    let sign = if k >> d & 1 == 1 { 1.0 } else { -1.0 };
                    centre[d] + sign * 0.25 * side
                });
                children.push(child_centre);
                self.nodes.push(Node {
                    com: child_centre,
                    mass: 0.0,
                    second: [0.0; 6],
                    side: 0.5 * side,
                    lo: child_centre,
                    hi: child_centre,
                    start: (range.start + bounds[k]) as u32,
                    end: (range.start + bounds[k + 1]) as u32,
                    first_child: 0,
                    n_children: 0,
                });
            }
        }
        self.nodes[n].first_child = first_child as u32;
        self.nodes[n].n_children = children.len() as u8;
        for (c, child_centre) in children.into_iter().enumerate() {
            self.split(first_child + c, child_centre, depth + 1, pos, mass, order);
        }
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Whether the tree holds no particles.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Number of cells.
    pub fn n_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// ψ_i = −G Σ_{j≠i} m_j / sqrt(r_ij² + ε²) for every particle, in input order, with opening
    /// angle `opening_angle` (0 sums directly).
    ///
    /// # Errors
    /// [`TreeError::Invalid`] for an opening angle that is negative or not finite.
    pub fn potentials(&self, opening_angle: f64) -> Result<Vec<f64>, TreeError> {
        self.potentials_with_progress(opening_angle, &NoProgress)
    }

    /// [`PotentialTree::potentials`] reporting to `progress` (stage `"tree potentials"`) and
    /// stopping when it asks to.
    ///
    /// # Errors
    /// As [`PotentialTree::potentials`], and [`TreeError::Cancelled`].
    pub fn potentials_with_progress(
        &self,
        opening_angle: f64,
        progress: &dyn Progress,
    ) -> Result<Vec<f64>, TreeError> {
        validate_angle(opening_angle)?;
        let n = self.len();
        let theta2 = opening_angle * opening_angle;
        let eps2 = self.softening * self.softening;
        let n_chunks = self.leaves.len().div_ceil(LEAF_CHUNK);
        let done = AtomicUsize::new(0);
        // Leaves tile the tree order, so the chunks' outputs concatenate to it.
        let chunks: Vec<Vec<f64>> = self
            .leaves
            .par_chunks(LEAF_CHUNK)
            .map(|leaves| {
                progress.check()?;
                let mut walk = Walk::default();
                let mut out = Vec::new();
                for &b in leaves {
                    self.leaf_potentials(b as usize, theta2, eps2, &mut walk, &mut out);
                }
                let k = done.fetch_add(1, Ordering::Relaxed) + 1;
                progress.report("tree potentials", k as f64 / n_chunks as f64);
                Ok(out)
            })
            .collect::<Result<_, Cancelled>>()?;
        let mut psi = vec![0.0; n];
        for (t, v) in chunks.into_iter().flatten().enumerate() {
            psi[self.order[t]] = v;
        }
        Ok(psi)
    }

    /// Appends −G Σ_{j≠t} m_j / sqrt(r² + ε²) for every particle t of leaf `b` to `out`. One
    /// walk serves the whole leaf: a cell is used whole when the criterion holds at the point of
    /// the leaf's bounding box nearest to the cell's centre of mass, hence for every target in
    /// it.
    fn leaf_potentials(
        &self,
        b: usize,
        theta2: f64,
        eps2: f64,
        walk: &mut Walk,
        out: &mut Vec<f64>,
    ) {
        let leaf = &self.nodes[b];
        walk.clear();
        walk.stack.push(0);
        while let Some(n) = walk.stack.pop() {
            let node = &self.nodes[n as usize];
            if node.mass == 0.0 {
                continue;
            }
            if n as usize == b {
                continue;
            }
            let holds_leaf = node.start <= leaf.start && leaf.end <= node.end;
            if !holds_leaf {
                let dmin2: f64 = (0..3)
                    .map(|k| {
                        let gap = (leaf.lo[k] - node.com[k]).max(node.com[k] - leaf.hi[k]);
                        gap.max(0.0).powi(2)
                    })
                    .sum();
                if node.side * node.side < theta2 * dmin2 {
                    walk.push_cell(node);
                    continue;
                }
            }
            if node.n_children == 0 {
                for j in node.start as usize..node.end as usize {
                    walk.push_particle(self.pos[j], self.mass[j]);
                }
            } else {
                // Pushed in reverse so that children are visited in octant order.
                for c in (0..u32::from(node.n_children)).rev() {
                    walk.stack.push(node.first_child + c);
                }
            }
        }
        walk.pad();
        let own = leaf.start as usize..leaf.end as usize;
        for t in own.clone() {
            let x = self.pos[t];
            let mut sum = cell_sum(&walk.cells, &x, eps2) + particle_sum(&walk.particles, &x, eps2);
            for j in own.clone() {
                if j != t {
                    let p = self.pos[j];
                    let r2 = (x[0] - p[0]).powi(2) + (x[1] - p[1]).powi(2) + (x[2] - p[2]).powi(2);
                    sum += self.mass[j] / (r2 + eps2).sqrt();
                }
            }
            out.push(-G * sum);
        }
    }
}

/// Lanes of the interaction sums: independent partial sums in a fixed pattern, which lets the
/// compiler use vector instructions without making the result depend on anything but the input.
const LANES: usize = 4;

/// Scratch space of one leaf's walk: the interaction lists, each entry packed for the loops.
#[derive(Default)]
struct Walk {
    stack: Vec<u32>,
    /// Cells used whole: centre of mass x, y, z; mass; ½S_xx, ½S_yy, ½S_zz, S_xy, S_xz, S_yz;
    /// ½ tr S.
    cells: Vec<[f64; 11]>,
    /// Particles of opened leaves other than the target's: x, y, z, mass.
    particles: Vec<[f64; 4]>,
}

impl Walk {
    fn clear(&mut self) {
        self.stack.clear();
        self.cells.clear();
        self.particles.clear();
    }

    fn push_cell(&mut self, node: &Node) {
        let q = &node.second;
        self.cells.push([
            node.com[0],
            node.com[1],
            node.com[2],
            node.mass,
            0.5 * q[0],
            0.5 * q[1],
            0.5 * q[2],
            q[3],
            q[4],
            q[5],
            0.5 * (q[0] + q[1] + q[2]),
        ]);
    }

    fn push_particle(&mut self, x: [f64; 3], m: f64) {
        self.particles.push([x[0], x[1], x[2], m]);
    }

    /// Pads both lists with massless entries to a whole number of lanes; they add exact zeros.
    fn pad(&mut self) {
        while !self.cells.len().is_multiple_of(LANES) {
            self.cells.push([0.0; 11]);
        }
        while !self.particles.len().is_multiple_of(LANES) {
            self.particles.push([0.0; 4]);
        }
    }
}

/// Σ over the cells of the softened kernel expanded to second order about each centre of
/// mass: M/D + ½(3 dᵀS d/D⁵ − tr S/D³), D² = |x − c|² + ε².
#[multiversion(targets("x86_64+avx512f+avx2+avx", "x86_64+avx2+avx"))]
fn cell_sum(cells: &[[f64; 11]], x: &[f64; 3], eps2: f64) -> f64 {
    let mut acc = [0.0; LANES];
    for group in cells.chunks_exact(LANES) {
        for (a, c) in acc.iter_mut().zip(group) {
            let (dx, dy, dz) = (x[0] - c[0], x[1] - c[1], x[2] - c[2]);
            let inv = 1.0 / (dx * dx + dy * dy + dz * dz + eps2).sqrt();
            let inv2 = inv * inv;
            let dsd = c[4] * dx * dx
                + c[5] * dy * dy
                + c[6] * dz * dz
                + c[7] * dx * dy
                + c[8] * dx * dz
                + c[9] * dy * dz;
            *a += c[3] * inv + inv * inv2 * (3.0 * dsd * inv2 - c[10]);
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Σ m_j / sqrt(|x − x_j|² + ε²) over the particles.
#[multiversion(targets("x86_64+avx512f+avx2+avx", "x86_64+avx2+avx"))]
fn particle_sum(particles: &[[f64; 4]], x: &[f64; 3], eps2: f64) -> f64 {
    let mut acc = [0.0; LANES];
    for group in particles.chunks_exact(LANES) {
        for (a, p) in acc.iter_mut().zip(group) {
            let (dx, dy, dz) = (x[0] - p[0], x[1] - p[1], x[2] - p[2]);
            *a += p[3] / (dx * dx + dy * dy + dz * dz + eps2).sqrt();
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Mass, centre of mass and second moment about it of the particles `items`. The centre of mass
/// is accumulated relative to the cell centre to keep rounding small.
fn moments(
    items: &[usize],
    pos: &[[f64; 3]],
    mass: &[f64],
    centre: [f64; 3],
) -> (f64, [f64; 3], [f64; 6]) {
    let mut m = 0.0;
    let mut s = [0.0; 3];
    for &i in items {
        m += mass[i];
        for d in 0..3 {
            s[d] += mass[i] * (pos[i][d] - centre[d]);
        }
    }
    if m == 0.0 {
        return (0.0, centre, [0.0; 6]);
    }
    let com = [0, 1, 2].map(|d| centre[d] + s[d] / m);
    let mut q = [0.0; 6];
    for &i in items {
        let y = [0, 1, 2].map(|d| pos[i][d] - com[d]);
        let w = mass[i];
        q[0] += w * y[0] * y[0];
        q[1] += w * y[1] * y[1];
        q[2] += w * y[2] * y[2];
        q[3] += w * y[0] * y[1];
        q[4] += w * y[0] * y[2];
        q[5] += w * y[1] * y[2];
    }
    (m, com, q)
}

/// The softened potential sums ψ_i = −G Σ_{j≠i} m_j / sqrt(r_ij² + ε²) at every particle by a
/// Barnes–Hut tree with opening angle `opening_angle` (0 sums directly); lengths in any one unit
/// shared by `pos` and `softening`.
///
/// # Errors
/// As [`PotentialTree::new`] and [`PotentialTree::potentials`].
pub fn potentials(
    pos: &[[f64; 3]],
    mass: &[f64],
    softening: f64,
    opening_angle: f64,
) -> Result<Vec<f64>, TreeError> {
    validate_angle(opening_angle)?;
    PotentialTree::new(pos, mass, softening)?.potentials(opening_angle)
}

/// The same sums as [`potentials`] by direct summation, O(N²): for each i the terms are added in
/// index order, and targets are spread over threads, so the result is independent of the
/// thread count. Reports to `progress` (stage `"direct potentials"`).
///
/// # Errors
/// As [`PotentialTree::new`], and [`TreeError::Cancelled`].
pub fn direct_potentials(
    pos: &[[f64; 3]],
    mass: &[f64],
    softening: f64,
    progress: &dyn Progress,
) -> Result<Vec<f64>, TreeError> {
    validate_particles(pos, mass, softening)?;
    let n = pos.len();
    let eps2 = softening * softening;
    // Chunks shrink with N so that a chunk is roughly the same amount of work.
    let chunk = (1 << 24) / n.max(1);
    let chunk = chunk.clamp(1, 4096).next_multiple_of(TARGETS);
    let n_chunks = n.div_ceil(chunk);
    let done = AtomicUsize::new(0);
    let chunks: Vec<Vec<f64>> = (0..n_chunks)
        .into_par_iter()
        .map(|c| {
            progress.check()?;
            let targets = c * chunk..((c + 1) * chunk).min(n);
            let mut out = vec![0.0; targets.len()];
            for (b, block) in out.chunks_mut(TARGETS).enumerate() {
                direct_block(pos, mass, eps2, targets.start + b * TARGETS, block);
            }
            let k = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress.report("direct potentials", k as f64 / n_chunks as f64);
            Ok(out)
        })
        .collect::<Result<_, Cancelled>>()?;
    Ok(chunks.into_iter().flatten().collect())
}

/// Targets summed together by [`direct_potentials`]. Each has its own sum, added to in the same
/// order as alone, so the results are the same; the lanes let the compiler use vector
/// instructions and overlap the square roots, divisions and additions of different targets.
///
/// The sums are also compiled for wider vectors (AVX2, AVX-512), chosen at run time when the
/// processor has them. The bits do not change: the operations and their order are the same,
/// square roots and divisions are correctly rounded at any width, and nothing is fused into a
/// multiply-add (Rust never contracts floating-point expressions).
const TARGETS: usize = 8;

/// `out[k]` = ψ of target `first + k` (`out` holds at most [`TARGETS`]), each sum over the
/// other particles in index order.
#[multiversion(targets("x86_64+avx512f+avx2+avx", "x86_64+avx2+avx"))]
fn direct_block(pos: &[[f64; 3]], mass: &[f64], eps2: f64, first: usize, out: &mut [f64]) {
    let n = pos.len();
    // Lanes past the end repeat the last particle; their sums are dropped.
    let x: [[f64; TARGETS]; 3] =
        std::array::from_fn(|d| std::array::from_fn(|k| pos[(first + k).min(n - 1)][d]));
    let mut sum = [0.0f64; TARGETS];
    // The block's own particles are the only ones that skip a lane.
    let own = first..(first + TARGETS).min(n);
    add_sources(&mut sum, &x, &pos[..own.start], &mass[..own.start], eps2);
    for j in own.clone() {
        let p = pos[j];
        for (k, s) in sum.iter_mut().enumerate() {
            if first + k != j {
                let r2 =
                    (x[0][k] - p[0]).powi(2) + (x[1][k] - p[1]).powi(2) + (x[2][k] - p[2]).powi(2);
                *s += mass[j] / (r2 + eps2).sqrt();
            }
        }
    }
    add_sources(&mut sum, &x, &pos[own.end..], &mass[own.end..], eps2);
    for (o, s) in out.iter_mut().zip(sum) {
        *o = -G * s;
    }
}

/// Adds every source's term to each lane's sum, sources in order.
#[inline(always)]
fn add_sources(
    sum: &mut [f64; TARGETS],
    x: &[[f64; TARGETS]; 3],
    pos: &[[f64; 3]],
    mass: &[f64],
    eps2: f64,
) {
    for (p, &m) in pos.iter().zip(mass) {
        for k in 0..TARGETS {
            let r2 = (x[0][k] - p[0]).powi(2) + (x[1][k] - p[1]).powi(2) + (x[2][k] - p[2]).powi(2);
            sum[k] += m / (r2 + eps2).sqrt();
        }
    }
}
