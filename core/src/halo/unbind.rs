//! Iterative removal of unbound particles (Porciani, Dekel & Hoffman 2002, §3): in the current
//! centre-of-mass frame compute every particle's energy, remove the most unbound one, recompute,
//! and repeat until none is unbound; a removed particle re-enters when it is bound again.
//!
//! # Energies
//! B is the current bound set (initially every member). With x_cm, v_cm the mass-weighted mean
//! position and velocity of B, the specific energy of member i — in B or removed — is
//!
//! E_i = ½ |v_i − v_cm + [a H (x_i − x_cm)]|² + Φ_i,
//! Φ_i = −G Σ_{j∈B, j≠i} m_j / sqrt(a² |x_i − x_j|² + a² ε²),
//!
//! physical, in (km/s)²: x comoving Mpc/h, v peculiar km/s, m M☉/h, ε the comoving Plummer
//! softening, H = H(a) in km/s per Mpc/h and G = [`crate::units::G`] (the h cancels). The
//! bracketed Hubble-flow term is included when [`UnbindParams::hubble_flow`] is set.
//!
//! # Iteration
//! Each pass computes x_cm, v_cm and every E_i from the same state, then
//! 1. every removed particle with E_i < 0 re-enters B (ascending index), and
//! 2. of the particles that were in B when the pass began, the one with the largest E_i > 0
//!    leaves (ties: the lowest index).
//!
//! A pass that does neither ends the iteration ([`Unbound::converged`]). So does B falling
//! below two members: a single particle is not a bound system, and such a group is reported
//! with an empty bound set. A particle cannot come straight back after leaving: removing mass m
//! from B stretches its velocity and offset relative to the centre of mass by M/(M − m) while
//! its own Φ is unchanged, so its E only rises. Longer cycles through other particles' frame
//! shifts are not ruled out, so a pass cap of 4N + 100 guards against them; reaching it leaves
//! `converged` false and reports B as it stands.
//!
//! # Cost
//! The potentials Φ_i of all members are kept and updated by one particle's contribution, O(N),
//! when it leaves or re-enters (applied in the next pass's sweep over the members, in the order
//! of the changes); only the initial ones need the full sum: direct summation for
//! N ≤ [`UnbindParams::direct_max`], otherwise the Barnes–Hut tree of [`super::tree`]. Each
//! pass is O(N), so K removals cost O(K·N) after the initial sums. Work is split into fixed
//! chunks whose partial sums are combined in order, so the result does not depend on the number
//! of threads.

use std::ops::Range;

use multiversion::multiversion;
use rayon::prelude::*;
use thiserror::Error;

use super::tree::{self, TreeError};
use crate::progress::{Cancelled, Progress};
use crate::units::G;

/// Invalid unbinding input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum UnbindError {
    /// A parameter or input is out of range; the message names it.
    #[error("invalid unbinding input {field}: {detail}")]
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

impl From<TreeError> for UnbindError {
    fn from(e: TreeError) -> Self {
        match e {
            TreeError::Invalid { field, detail } => UnbindError::Invalid { field, detail },
            TreeError::Cancelled(c) => UnbindError::Cancelled(c),
        }
    }
}

fn invalid(field: &'static str, detail: String) -> UnbindError {
    UnbindError::Invalid { field, detail }
}

/// How energies are computed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UnbindParams {
    /// Comoving Plummer softening, Mpc/h.
    pub softening_mpc_h: f64,
    /// Include the Hubble flow a·H·(x − x_cm) in the kinetic energy.
    pub hubble_flow: bool,
    /// Groups larger than this get their initial potentials from a Barnes–Hut tree instead of
    /// direct summation.
    pub direct_max: usize,
    /// Barnes–Hut opening angle θ: a cell of side s is used whole when s < θ·d, d the distance
    /// from its centre of mass to the bounding box of the target's leaf ([`super::tree`]).
    pub opening_angle: f64,
}

impl UnbindParams {
    /// Default for [`UnbindParams::direct_max`]: direct summation is exact, and up to this size
    /// it takes well under 0.1 s on two cores; it covers the paper's haloes (N ≤ 3000 bound)
    /// with their FoF interlopers.
    pub const DEFAULT_DIRECT_MAX: usize = 5000;

    /// Default for [`UnbindParams::opening_angle`]: relative RMS potential error ≈ 4e-5, largest
    /// ≈ 2e-4.
    pub const DEFAULT_OPENING_ANGLE: f64 = 0.5;

    /// Parameters for comoving softening `softening_mpc_h` (Mpc/h) with the Hubble flow
    /// included, direct summation up to [`Self::DEFAULT_DIRECT_MAX`] members and θ =
    /// [`Self::DEFAULT_OPENING_ANGLE`] above. Not validated here: see [`Self::validate`].
    pub fn new(softening_mpc_h: f64) -> Self {
        UnbindParams {
            softening_mpc_h,
            hubble_flow: true,
            direct_max: Self::DEFAULT_DIRECT_MAX,
            opening_angle: Self::DEFAULT_OPENING_ANGLE,
        }
    }

    /// Checks that the softening and the opening angle are positive and finite.
    ///
    /// # Errors
    /// [`UnbindError::Invalid`] naming the bad parameter.
    pub fn validate(&self) -> Result<(), UnbindError> {
        if !(self.softening_mpc_h.is_finite() && self.softening_mpc_h > 0.0) {
            return Err(invalid(
                "softening_mpc_h",
                format!("{} is not a positive number", self.softening_mpc_h),
            ));
        }
        if !(self.opening_angle.is_finite() && self.opening_angle > 0.0) {
            return Err(invalid(
                "opening_angle",
                format!("{} is not a positive number", self.opening_angle),
            ));
        }
        Ok(())
    }
}

/// The epoch at which energies are evaluated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Epoch {
    /// Scale factor.
    pub scale_factor: f64,
    /// H(a) in km/s per Mpc/h.
    pub hubble: f64,
}

/// One change of the bound set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    /// Member `index` left B in pass `pass` (counted from 0).
    Left {
        /// The pass.
        pass: usize,
        /// The member's index into the group's arrays.
        index: usize,
    },
    /// Member `index` re-entered B in pass `pass`.
    Reentered {
        /// The pass.
        pass: usize,
        /// The member's index into the group's arrays.
        index: usize,
    },
}

/// The outcome of unbinding one group.
#[derive(Debug, Clone, PartialEq)]
pub struct Unbound {
    /// Indices (into the group's arrays) of the bound particles, ascending. Empty when fewer than
    /// two remained.
    pub bound: Vec<usize>,
    /// Passes that changed the bound set (each removes at most one particle and re-admits any
    /// number); the final pass that changes nothing is not counted.
    pub iterations: usize,
    /// Whether the iteration ended by its own rule (no change, or fewer than two bound) rather
    /// than by the pass cap of 4N + 100.
    pub converged: bool,
    /// Every removal and re-entry, in the order applied.
    pub changes: Vec<Change>,
}

impl Unbound {
    /// Number of removals.
    pub fn removals(&self) -> usize {
        self.changes
            .iter()
            .filter(|c| matches!(c, Change::Left { .. }))
            .count()
    }

    /// Number of re-entries.
    pub fn reentries(&self) -> usize {
        self.changes.len() - self.removals()
    }
}

/// Elements per chunk of the O(N) passes. Fixed, so partial sums and hence results do not
/// depend on the number of threads.
const CHUNK: usize = 4096;

/// Energies computed before each scan in the O(N) passes.
const ENERGY_BLOCK: usize = 64;

/// Below this many members the O(N) passes run on the calling thread: the work per pass is
/// smaller than the cost of waking the pool.
const PARALLEL_MIN: usize = 4 * CHUNK;

/// `f` over the fixed chunks of `0..n`, in order; in parallel for large `n`.
fn over_chunks<T: Send>(n: usize, f: impl Fn(Range<usize>) -> T + Sync + Send) -> Vec<T> {
    let ranges = (0..n.div_ceil(CHUNK)).map(|c| c * CHUNK..((c + 1) * CHUNK).min(n));
    if n >= PARALLEL_MIN {
        ranges.collect::<Vec<_>>().into_par_iter().map(f).collect()
    } else {
        ranges.map(f).collect()
    }
}

/// Adds `sign_gm / sqrt(|x − y|² + ε²)` to `psi` at every position `x` (given by axis). Compiled
/// for wider vectors too, with the same bits (see [`super::tree`]'s direct sums).
#[multiversion(targets("x86_64+avx512f+avx2+avx", "x86_64+avx2+avx"))]
fn add_term(psi: &mut [f64], [ax, ay, az]: [&[f64]; 3], y: [f64; 3], sign_gm: f64, eps2: f64) {
    for (((p, &x0), &x1), &x2) in psi.iter_mut().zip(ax).zip(ay).zip(az) {
        let r2 = (x0 - y[0]).powi(2) + (x1 - y[1]).powi(2) + (x2 - y[2]).powi(2);
        *p += sign_gm / (r2 + eps2).sqrt();
    }
}

/// What one chunk of a pass found: removed members to re-admit, and the most unbound member
/// of B (energy, index).
struct ChunkScan {
    reenter: Vec<usize>,
    worst: Option<(f64, usize)>,
}

/// Unbinds one group. `pos` are the members' comoving positions already unwrapped around the
/// group (contiguous, no periodic images needed), `vel` their peculiar velocities (km/s) and
/// `mass` their masses (M☉/h). Energies are physical: separations a·Δx, softening a·ε,
/// G = [`crate::units::G`]; the module documentation gives the exact rules. Groups of fewer than
/// two members are returned with an empty bound set.
///
/// # Errors
/// Mismatched lengths, non-finite values, non-positive masses, a non-positive softening, scale
/// factor or opening angle, a non-finite H, or cancellation.
pub fn unbind_group(
    pos: &[[f64; 3]],
    vel: &[[f64; 3]],
    mass: &[f64],
    epoch: Epoch,
    params: &UnbindParams,
    progress: &dyn Progress,
) -> Result<Unbound, UnbindError> {
    params.validate()?;
    let n = pos.len();
    if vel.len() != n {
        return Err(invalid(
            "vel",
            format!("{} velocities for {n} positions", vel.len()),
        ));
    }
    tree::validate_particles(pos, mass, params.softening_mpc_h)?;
    if let Some(i) = vel.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
        return Err(invalid(
            "vel",
            format!("velocity {i} = {:?} is not finite", vel[i]),
        ));
    }
    if let Some(i) = mass.iter().position(|&m| m <= 0.0) {
        return Err(invalid(
            "mass",
            format!("mass {i} = {} is not positive", mass[i]),
        ));
    }
    let a = epoch.scale_factor;
    if !(a.is_finite() && a > 0.0) {
        return Err(invalid(
            "scale_factor",
            format!("{a} is not a positive number"),
        ));
    }
    if !epoch.hubble.is_finite() {
        return Err(invalid("hubble", format!("{} is not finite", epoch.hubble)));
    }
    if n < 2 {
        return Ok(Unbound {
            bound: Vec::new(),
            iterations: 0,
            converged: true,
            changes: Vec::new(),
        });
    }

    let eps = params.softening_mpc_h;
    let eps2 = eps * eps;
    // Comoving potentials ψ = a Φ of every member due to the current B.
    let mut psi = if n <= params.direct_max {
        tree::direct_potentials(pos, mass, eps, progress)?
    } else {
        tree::PotentialTree::new(pos, mass, eps)?
            .potentials_with_progress(params.opening_angle, progress)?
    };
    let inv_a = 1.0 / a;
    let hubble = if params.hubble_flow {
        a * epoch.hubble
    } else {
        0.0
    };
    // Positions relative to one member keep the centre-of-mass sums well conditioned.
    let origin = pos[0];

    // Positions by axis, so that the per-change sweep below runs on vectors.
    let axes: [Vec<f64>; 3] = std::array::from_fn(|d| pos.iter().map(|p| p[d]).collect());
    let vel_axes: [Vec<f64>; 3] = std::array::from_fn(|d| vel.iter().map(|v| v[d]).collect());

    let mut in_b = vec![true; n];
    let mut n_b = n;
    // Each chunk's partial sums for the centre of mass. A pass changes one or a few members,
    // so only their chunks are summed again, each exactly as in a full sum.
    let chunk_sums = |r: Range<usize>, in_b: &[bool]| {
        let mut s = [0.0; 7];
        for i in r {
            if in_b[i] {
                let m = mass[i];
                s[0] += m;
                for d in 0..3 {
                    s[1 + d] += m * (pos[i][d] - origin[d]);
                    s[4 + d] += m * vel[i][d];
                }
            }
        }
        s
    };
    let mut partial = over_chunks(n, |r| chunk_sums(r, &in_b));
    let mut stale: Vec<usize> = Vec::new();
    // Contributions ±G m_j of the previous pass's changes, not yet in `psi`.
    let mut pending: Vec<(usize, f64)> = Vec::new();
    let mut changes = Vec::new();
    let cap = 4 * n + 100;
    let mut iterations = 0;
    let mut converged = false;
    loop {
        if iterations % 64 == 0 {
            progress.check()?;
            progress.report("unbinding", n_b as f64 / n as f64);
        }
        if n_b < 2 {
            converged = true;
            break;
        }
        if iterations >= cap {
            break;
        }

        // Centre of mass and bulk velocity of B.
        stale.sort_unstable();
        stale.dedup();
        for &c in &stale {
            partial[c] = chunk_sums(c * CHUNK..((c + 1) * CHUNK).min(n), &in_b);
        }
        stale.clear();
        let mut s = [0.0; 7];
        for p in &partial {
            for k in 0..7 {
                s[k] += p[k];
            }
        }
        let x_cm = [0, 1, 2].map(|d| origin[d] + s[1 + d] / s[0]);
        let v_cm = [0, 1, 2].map(|d| s[4 + d] / s[0]);

        // One sweep: bring every ψ_k up to date with the previous pass's changes, then compute
        // E_k and note what this pass changes. The contributions are added in the order the
        // changes were made, as if applied one at a time.
        let scans = {
            let chunks: Vec<&mut [f64]> = psi.chunks_mut(CHUNK).collect();
            let pending = &pending;
            let work = |(c, psi): (usize, &mut [f64])| {
                let mut scan = ChunkScan {
                    reenter: Vec::new(),
                    worst: None,
                };
                let first = c * CHUNK;
                let [ax, ay, az] = [0, 1, 2].map(|d| &axes[d][first..first + psi.len()]);
                for &(j, sign_gm) in pending {
                    let y = pos[j];
                    // j gets no term of its own: keep its value aside rather than branch in
                    // the loop.
                    let own = j.checked_sub(first).filter(|&k| k < psi.len());
                    let kept = own.map(|k| psi[k]);
                    add_term(psi, [ax, ay, az], y, sign_gm, eps2);
                    if let (Some(k), Some(v)) = (own, kept) {
                        psi[k] = v;
                    }
                }
                // Energies a block at a time (vector instructions), then the scan in order.
                let [vx, vy, vz] = [0, 1, 2].map(|d| &vel_axes[d][first..first + psi.len()]);
                let mut energy = [0.0; ENERGY_BLOCK];
                for b in (0..psi.len()).step_by(ENERGY_BLOCK) {
                    let r = b..(b + ENERGY_BLOCK).min(psi.len());
                    let es = &mut energy[..r.len()];
                    for (k, e) in r.clone().zip(es.iter_mut()) {
                        let w0 = vx[k] - v_cm[0] + hubble * (ax[k] - x_cm[0]);
                        let w1 = vy[k] - v_cm[1] + hubble * (ay[k] - x_cm[1]);
                        let w2 = vz[k] - v_cm[2] + hubble * (az[k] - x_cm[2]);
                        *e = 0.5 * (w0 * w0 + w1 * w1 + w2 * w2) + psi[k] * inv_a;
                    }
                    for (k, &e) in r.zip(es.iter()) {
                        let i = first + k;
                        if in_b[i] {
                            // Strictly larger, so the lowest index wins a tie.
                            if e > 0.0 && scan.worst.is_none_or(|(ew, _)| e > ew) {
                                scan.worst = Some((e, i));
                            }
                        } else if e < 0.0 {
                            scan.reenter.push(i);
                        }
                    }
                }
                scan
            };
            if n >= PARALLEL_MIN {
                chunks
                    .into_par_iter()
                    .enumerate()
                    .map(work)
                    .collect::<Vec<_>>()
            } else {
                chunks.into_iter().enumerate().map(work).collect()
            }
        };
        let mut worst: Option<(f64, usize)> = None;
        for scan in &scans {
            if let Some((e, i)) = scan.worst
                && worst.is_none_or(|(ew, _)| e > ew)
            {
                worst = Some((e, i));
            }
        }
        let reenter: Vec<usize> = scans.into_iter().flat_map(|s| s.reenter).collect();
        if reenter.is_empty() && worst.is_none() {
            converged = true;
            break;
        }

        // A re-entering particle deepens everyone else's potential, a leaving one lifts it.
        pending.clear();
        for &i in &reenter {
            pending.push((i, -G * mass[i]));
            in_b[i] = true;
            stale.push(i / CHUNK);
            n_b += 1;
            changes.push(Change::Reentered {
                pass: iterations,
                index: i,
            });
        }
        if let Some((_, i)) = worst {
            pending.push((i, G * mass[i]));
            in_b[i] = false;
            stale.push(i / CHUNK);
            n_b -= 1;
            changes.push(Change::Left {
                pass: iterations,
                index: i,
            });
        }
        iterations += 1;
    }

    let bound = if n_b < 2 {
        Vec::new()
    } else {
        (0..n).filter(|&i| in_b[i]).collect()
    };
    progress.report("unbinding", 1.0);
    Ok(Unbound {
        bound,
        iterations,
        converged,
        changes,
    })
}
