//! Haloes (§3 of the paper): friends-of-friends groups at the selection snapshot, iterative
//! unbinding of every group, per-halo properties, and the selection cut on the bound size.
//!
//! [`find_haloes`] runs the whole chain on a [`Snapshot`]. Every FoF group is unbound, the
//! largest clusters too, and the cut `min < n_bound ≤ max` is applied afterwards, so the §3
//! unbinding statistics ([`UnbindingSummary`]) cover all groups.

pub mod catalogue;
pub mod fof;
pub mod tree;
pub mod unbind;

use rayon::prelude::*;
use thiserror::Error;

use crate::cosmology::Cosmology;
use crate::periodic::{unwrap_around, wrap};
use crate::progress::{CancelOnly, Cancelled, Progress};
use crate::snapshot::Snapshot;
use crate::torque::protohalo::{mass_weighted_mean, spin_about_mean};
use crate::units::G;
use fof::{FofError, FofGroups, FofParams, find_groups};
use unbind::{Epoch, UnbindError, UnbindParams, unbind_group};

/// Why haloes could not be found.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum HaloError {
    /// Friends-of-friends failed.
    #[error(transparent)]
    Fof(#[from] FofError),
    /// Unbinding failed.
    #[error(transparent)]
    Unbind(#[from] UnbindError),
    /// A parameter is out of range; the message names it.
    #[error("invalid halo parameter {field}: {detail}")]
    Invalid {
        /// Parameter name.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// A simulation code's catalogue does not fit the snapshot it is paired with.
    #[error("halo catalogue: {0}")]
    Catalogue(String),
    /// Cancelled through the progress handle.
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

/// The bound-size cut `min_exclusive < n_bound ≤ max_inclusive` (the paper: 100 < N ≤ 3000).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SizeCut {
    /// Haloes need more bound particles than this.
    pub min_exclusive: usize,
    /// Haloes may have at most this many bound particles; `None` for no upper limit.
    pub max_inclusive: Option<usize>,
}

impl SizeCut {
    /// The paper's cut, 100 < N ≤ 3000.
    pub const PAPER: SizeCut = SizeCut {
        min_exclusive: 100,
        max_inclusive: Some(3000),
    };

    /// Whether a halo of `n_bound` particles passes. Haloes with no bound particles never do.
    pub fn accepts(&self, n_bound: usize) -> bool {
        n_bound > self.min_exclusive
            && n_bound > 0
            && self.max_inclusive.is_none_or(|max| n_bound <= max)
    }
}

/// Everything that defines a halo catalogue.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HaloParams {
    /// Friends-of-friends linking length and smallest group.
    pub fof: FofParams,
    /// Unbinding, or `None` to keep every FoF member (n_bound = n_fof).
    pub unbind: Option<UnbindParams>,
    /// The selection cut on n_bound.
    pub cut: SizeCut,
}

/// The Plummer softening assumed when the simulation's metadata gives none: a tenth of the
/// mean inter-particle spacing (the paper's 36 kpc/h at 0.33 Mpc/h), comoving Mpc/h.
pub fn default_softening(box_size: f64, n_particles: usize) -> f64 {
    0.1 * box_size / (n_particles as f64).cbrt()
}

/// One halo: a FoF group after unbinding. Positions comoving Mpc/h, velocities peculiar km/s,
/// masses M☉/h.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Halo {
    /// Number of the group: its rank among the FoF groups (0 = largest), or its number in
    /// the simulation code's own catalogue.
    pub id: usize,
    /// FoF members.
    pub n_fof: usize,
    /// Bound members.
    pub n_bound: usize,
    /// Bound mass, M☉/h.
    pub mass: f64,
    /// Centre of mass of the bound particles, wrapped into the box, comoving Mpc/h (`x`, as
    /// the result document names it).
    #[serde(rename = "x")]
    pub cm: [f64; 3],
    /// Mass-weighted mean peculiar velocity of the bound particles, km/s.
    #[serde(rename = "v")]
    pub vel: [f64; 3],
    /// Angular momentum about the centre of mass, L = a Σ m (x − x_cm) × (v − v_cm), in
    /// M☉/h · Mpc/h · km/s (x comoving, so a·x is physical; `l_true`, as the document).
    #[serde(rename = "l_true")]
    pub angular_momentum: [f64; 3],
    /// Bullock et al. (2001) spin parameter λ' = |L| / (√2 M V R), with R the virial radius of
    /// the bound mass ([`virial_radius`]) and V² = GM/R; `NaN` when the halo has no mass.
    pub lambda_prime: f64,
    /// (n_fof − n_bound) / n_fof.
    pub removed_fraction: f64,
    /// Whether the unbinding iteration converged (always true without unbinding).
    pub unbinding_converged: bool,
    /// Particle IDs of the bound members, ascending.
    pub members: Vec<u64>,
}

/// The unbinding statistics quoted in §3.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UnbindingSummary {
    /// FoF groups found (with at least the minimum group size).
    pub n_fof_groups: usize,
    /// Haloes passing the size cut.
    pub n_selected: usize,
    /// Mean removed fraction of haloes whose bound size falls in each bin.
    pub removed_fraction_by_size: Vec<FractionBin>,
    /// FoF groups of more than 100 particles that end with 10 bound particles or fewer
    /// (the paper: 7 out of ~7300).
    pub fof_over_100_bound_at_most_10: usize,
    /// Groups whose unbinding hit its iteration cap.
    pub not_converged: usize,
}

/// Mean removed fraction of the haloes with `n_min < n_bound ≤ n_max`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FractionBin {
    /// Exclusive lower bound on n_bound.
    pub n_min: usize,
    /// Inclusive upper bound on n_bound.
    pub n_max: usize,
    /// Haloes in the bin.
    pub n_haloes: usize,
    /// Their mean (n_fof − n_bound)/n_fof; `None` for an empty bin.
    pub mean_removed_fraction: Option<f64>,
}

/// A halo catalogue: the selected haloes and the statistics over all groups.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HaloCatalogue {
    /// Selected haloes, largest FoF group first.
    pub haloes: Vec<Halo>,
    /// Statistics over every FoF group.
    pub summary: UnbindingSummary,
}

/// The paper's size bins for the removed fraction: (100, 200], (200, 1000], (1000, 3000].
pub const SUMMARY_BINS: [(usize, usize); 3] = [(100, 200), (200, 1000), (1000, 3000)];

/// Virial radius (physical Mpc/h) of mass `m` (M☉/h) at scale factor a: the radius of a sphere
/// of mean density Δ_c ρ_crit(a), with Δ_c from Bryan & Norman (1998) — 18π² + 82x − 39x² for
/// Λ models, 18π² + 60x − 32x² without Λ, x = Ω_m(a) − 1 (178 in Einstein–de Sitter).
pub fn virial_radius(cosmo: &Cosmology, a: f64, m: f64) -> f64 {
    let x = cosmo.omega_m_at(a) - 1.0;
    let pi2 = std::f64::consts::PI.powi(2);
    let delta = if cosmo.omega_lambda != 0.0 {
        18.0 * pi2 + 82.0 * x - 39.0 * x * x
    } else {
        18.0 * pi2 + 60.0 * x - 32.0 * x * x
    };
    let h = cosmo.hubble(a);
    let rho_crit = 3.0 * h * h / (8.0 * std::f64::consts::PI * G);
    (3.0 * m / (4.0 * std::f64::consts::PI * delta * rho_crit)).cbrt()
}

/// Refuses a scale factor the unbinding energies cannot use, before any work is done.
fn check_scale_factor(a: f64) -> Result<(), HaloError> {
    if a.is_finite() && a > 0.0 {
        return Ok(());
    }
    Err(HaloError::Invalid {
        field: "scale_factor",
        detail: format!("{a} is not positive"),
    })
}

/// Finds, unbinds and selects the haloes of `snap`. `cosmo` gives H(a) for the Hubble-flow
/// term and the virial radius; pass the simulation's own (its metadata, or its header).
///
/// # Errors
/// Invalid parameters or input (named), or cancellation.
pub fn find_haloes(
    snap: &Snapshot,
    cosmo: &Cosmology,
    params: &HaloParams,
    progress: &dyn Progress,
) -> Result<HaloCatalogue, HaloError> {
    let a = snap.scale_factor;
    check_scale_factor(a)?;
    progress.report("fof", 0.0);
    let groups = find_groups(&snap.pos, &snap.ids, snap.box_mpc_h, &params.fof, progress)?;
    progress.report("fof", 1.0);
    let numbers: Vec<usize> = (0..groups.len()).collect();
    haloes_from_groups(snap, &groups, &numbers, cosmo, params, progress)
}

/// Unbinds and selects given groups of `snap` (from friends-of-friends, or a simulation
/// code's own catalogue): `groups`' members sorted by particle ID, `numbers[g]` the halo ID of
/// group g. `params.fof` is not used. The chain after FoF in [`find_haloes`].
///
/// # Errors
/// An invalid scale factor, unbinding failure, or cancellation.
pub fn haloes_from_groups(
    snap: &Snapshot,
    groups: &FofGroups,
    numbers: &[usize],
    cosmo: &Cosmology,
    params: &HaloParams,
    progress: &dyn Progress,
) -> Result<HaloCatalogue, HaloError> {
    let a = snap.scale_factor;
    check_scale_factor(a)?;
    if numbers.len() != groups.len() {
        return Err(HaloError::Invalid {
            field: "numbers",
            detail: format!("{} numbers for {} groups", numbers.len(), groups.len()),
        });
    }
    let epoch = Epoch {
        scale_factor: a,
        hubble: cosmo.hubble(a),
    };
    let n_groups = groups.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let haloes: Vec<Halo> = (0..n_groups)
        .into_par_iter()
        .map(|g| {
            progress.check()?;
            // The catalogue reports "unbind" per halo; one halo's own reports are dropped.
            let quiet = CancelOnly(progress);
            let halo = build_halo(
                snap,
                groups.group(g),
                numbers[g],
                cosmo,
                epoch,
                params,
                &quiet,
            )?;
            let finished = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if finished.is_multiple_of(256) {
                progress.report("unbind", finished as f64 / n_groups as f64);
            }
            Ok(halo)
        })
        .collect::<Result<_, HaloError>>()?;
    progress.report("unbind", 1.0);
    let summary = summarise(&haloes, &params.cut);
    let haloes = haloes
        .into_iter()
        .filter(|h| params.cut.accepts(h.n_bound))
        .collect();
    Ok(HaloCatalogue { haloes, summary })
}

#[allow(clippy::too_many_arguments)]
fn build_halo(
    snap: &Snapshot,
    members: &[usize],
    id: usize,
    cosmo: &Cosmology,
    epoch: Epoch,
    params: &HaloParams,
    progress: &dyn Progress,
) -> Result<Halo, HaloError> {
    let l = snap.box_mpc_h;
    // Members are sorted by ID: unwrap around the lowest-ID member.
    let raw: Vec<[f64; 3]> = members.iter().map(|&i| snap.pos[i]).collect();
    let pos = unwrap_around(&raw, &raw[0], l);
    let vel: Vec<[f64; 3]> = members.iter().map(|&i| snap.vel[i]).collect();
    let mass: Vec<f64> = members.iter().map(|&i| snap.particle_mass(i)).collect();
    let (bound, converged) = match &params.unbind {
        Some(u) => {
            let r = unbind_group(&pos, &vel, &mass, epoch, u, progress)?;
            (r.bound, r.converged)
        }
        None => ((0..members.len()).collect(), true),
    };
    let n_fof = members.len();
    let n_bound = bound.len();
    let total: f64 = bound.iter().map(|&i| mass[i]).sum();
    let (cm, vcm, spin) = if total > 0.0 {
        let bound_pos: Vec<[f64; 3]> = bound.iter().map(|&i| pos[i]).collect();
        let bound_vel: Vec<[f64; 3]> = bound.iter().map(|&i| vel[i]).collect();
        let bound_mass: Vec<f64> = bound.iter().map(|&i| mass[i]).collect();
        (
            mass_weighted_mean(&bound_pos, &bound_mass),
            mass_weighted_mean(&bound_vel, &bound_mass),
            spin_about_mean(&bound_pos, &bound_vel, &bound_mass, epoch.scale_factor),
        )
    } else {
        ([0.0; 3], [0.0; 3], [0.0; 3])
    };
    let lambda_prime = if total > 0.0 {
        let r = virial_radius(cosmo, epoch.scale_factor, total);
        let v = (G * total / r).sqrt();
        let j = spin.iter().map(|c| c * c).sum::<f64>().sqrt();
        j / (std::f64::consts::SQRT_2 * total * v * r)
    } else {
        f64::NAN
    };
    let mut ids: Vec<u64> = bound.iter().map(|&i| snap.ids[members[i]]).collect();
    ids.sort_unstable();
    Ok(Halo {
        id,
        n_fof,
        n_bound,
        mass: total,
        cm: cm.map(|c| wrap(c, l)),
        vel: vcm,
        angular_momentum: spin,
        lambda_prime,
        removed_fraction: (n_fof - n_bound) as f64 / n_fof as f64,
        unbinding_converged: converged,
        members: ids,
    })
}

fn summarise(haloes: &[Halo], cut: &SizeCut) -> UnbindingSummary {
    let removed_fraction_by_size = SUMMARY_BINS
        .iter()
        .map(|&(n_min, n_max)| {
            let in_bin: Vec<f64> = haloes
                .iter()
                .filter(|h| h.n_bound > n_min && h.n_bound <= n_max)
                .map(|h| h.removed_fraction)
                .collect();
            FractionBin {
                n_min,
                n_max,
                n_haloes: in_bin.len(),
                mean_removed_fraction: (!in_bin.is_empty())
                    .then(|| in_bin.iter().sum::<f64>() / in_bin.len() as f64),
            }
        })
        .collect();
    UnbindingSummary {
        n_fof_groups: haloes.len(),
        n_selected: haloes.iter().filter(|h| cut.accepts(h.n_bound)).count(),
        removed_fraction_by_size,
        fof_over_100_bound_at_most_10: haloes
            .iter()
            .filter(|h| h.n_fof > 100 && h.n_bound <= 10)
            .count(),
        not_converged: haloes.iter().filter(|h| !h.unbinding_converged).count(),
    }
}
