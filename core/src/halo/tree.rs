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
//! of mass c and second moment S = Σ m (x − c)(x − c)ᵀ. A cell of side s whose centre of mass is
//! at distance d from the target is used whole when
//!
//! s < θ·d  and the cell does not contain the target,
//!
//! and then contributes the Plummer kernel expanded to second order about c,
//!
//! −G [M/D + ½ (3 dᵀS d / D⁵ − tr S / D³)],  D² = d² + ε²,
//!
//! which is the exact Taylor expansion of the *softened* kernel (so tr S does not drop out as it
//! would for a Newtonian quadrupole); the dipole vanishes about the centre of mass. Otherwise the
//! cell is opened; leaves are summed directly. θ = 0 sums everything directly. With θ = 0.5 the
//! relative RMS error of ψ is a few 1e-5 on random and clustered sets (see `core/tests/unbind.rs`).
//!
//! Every target is evaluated independently, in a fixed order, so the result does not depend on
//! the number of threads.

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use thiserror::Error;

use crate::progress::{Cancelled, NoProgress, Progress};
use crate::units::G;

/// Cells with at most this many particles are leaves.
pub const LEAF_SIZE: usize = 8;

/// Cells at this depth are leaves whatever their population (coincident particles).
pub const MAX_DEPTH: usize = 64;

/// Targets evaluated per parallel task; also the granularity of progress reports.
const TARGET_CHUNK: usize = 512;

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
        let (m, com, second) = moments(&order[range.clone()], pos, mass, centre);
        {
            let node = &mut self.nodes[n];
            node.mass = m;
            node.com = com;
            node.second = second;
        }
        if range.len() <= LEAF_SIZE || depth >= MAX_DEPTH {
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
        let n_chunks = n.div_ceil(TARGET_CHUNK);
        let done = AtomicUsize::new(0);
        // Targets in tree order: neighbours walk nearly the same cells.
        let chunks: Vec<Vec<f64>> = (0..n_chunks)
            .into_par_iter()
            .map(|c| {
                progress.check()?;
                let range = c * TARGET_CHUNK..((c + 1) * TARGET_CHUNK).min(n);
                let mut stack = Vec::with_capacity(8 * MAX_DEPTH);
                let out = range
                    .map(|t| -G * self.sum_at(t, theta2, eps2, &mut stack))
                    .collect();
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

    /// Σ_{j≠t} m_j / sqrt(r² + ε²) at tree position `t`, by the tree walk.
    fn sum_at(&self, t: usize, theta2: f64, eps2: f64, stack: &mut Vec<u32>) -> f64 {
        let x = self.pos[t];
        let t32 = t as u32;
        let mut sum = 0.0;
        stack.clear();
        stack.push(0);
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            if node.mass == 0.0 {
                continue;
            }
            let contains = node.start <= t32 && t32 < node.end;
            if !contains {
                let d = [0, 1, 2].map(|k| x[k] - node.com[k]);
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                if node.side * node.side < theta2 * r2 {
                    sum += multipole(node, d, r2 + eps2);
                    continue;
                }
            }
            if node.n_children == 0 {
                sum += self.leaf_sum(node.start as usize..node.end as usize, t, &x, eps2);
            } else {
                // Pushed in reverse so that children are visited in octant order.
                for c in (0..u32::from(node.n_children)).rev() {
                    stack.push(node.first_child + c);
                }
            }
        }
        sum
    }

    fn leaf_sum(&self, range: Range<usize>, t: usize, x: &[f64; 3], eps2: f64) -> f64 {
        let mut sum = 0.0;
        for j in range {
            if j == t {
                continue;
            }
            let p = self.pos[j];
            let r2 = (x[0] - p[0]).powi(2) + (x[1] - p[1]).powi(2) + (x[2] - p[2]).powi(2);
            sum += self.mass[j] / (r2 + eps2).sqrt();
        }
        sum
    }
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

/// The second-order expansion of Σ m_j / sqrt(|x − x_j|² + ε²) about the centre of mass, at
/// offset `d` = x − c with `big_d2` = |d|² + ε².
#[inline]
fn multipole(node: &Node, d: [f64; 3], big_d2: f64) -> f64 {
    let inv_d = 1.0 / big_d2.sqrt();
    let inv_d2 = inv_d * inv_d;
    let inv_d3 = inv_d * inv_d2;
    let q = &node.second;
    let dsd = q[0] * d[0] * d[0]
        + q[1] * d[1] * d[1]
        + q[2] * d[2] * d[2]
        + 2.0 * (q[3] * d[0] * d[1] + q[4] * d[0] * d[2] + q[5] * d[1] * d[2]);
    let trace = q[0] + q[1] + q[2];
    node.mass * inv_d + 0.5 * inv_d3 * (3.0 * dsd * inv_d2 - trace)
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
    let chunk = chunk.clamp(1, 4096);
    let n_chunks = n.div_ceil(chunk);
    let done = AtomicUsize::new(0);
    let chunks: Vec<Vec<f64>> = (0..n_chunks)
        .into_par_iter()
        .map(|c| {
            progress.check()?;
            let out = (c * chunk..((c + 1) * chunk).min(n))
                .map(|i| {
                    let x = pos[i];
                    let mut sum = 0.0;
                    for (j, (p, m)) in pos.iter().zip(mass).enumerate() {
                        if j != i {
                            let r2 = (x[0] - p[0]).powi(2)
                                + (x[1] - p[1]).powi(2)
                                + (x[2] - p[2]).powi(2);
                            sum += m / (r2 + eps2).sqrt();
                        }
                    }
                    -G * sum
                })
                .collect();
            let k = done.fetch_add(1, Ordering::Relaxed) + 1;
            progress.report("direct potentials", k as f64 / n_chunks as f64);
            Ok(out)
        })
        .collect::<Result<_, Cancelled>>()?;
    Ok(chunks.into_iter().flatten().collect())
}
