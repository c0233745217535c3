//! The embedded demo universe: a Gaussian random field on a lattice, Zel'dovich initial
//! conditions and a particle-mesh N-body run to z = 0, so that the whole analysis runs on a fresh
//! machine with no download.
//!
//! The defaults are the paper's τCDM (Ω_m = 1, h = 0.5, Efstathiou–Bond–White spectrum with
//! Γ = 0.21, n = 1, σ8 = 0.51) at its particle mass (1.0e10 M☉/h for a 64³ lattice in a
//! 21.1375 Mpc/h box) and its output redshifts 50, 3, 1.2, 0.6, 0.2, 0.
//!
//! Particle IDs follow the lattice, `id = 1 + (i·N + j)·N + k` with i the slowest index (x) and
//! unperturbed position q = (i, j, k)·L/N (no half-cell offset): the N-GenIC convention, also
//! GADGET-4's.

pub mod ic;
pub mod pm;

use thiserror::Error;

use crate::cosmology::Cosmology;
use crate::periodic::wrap;
use crate::snapshot::{ParticleMass, Snapshot, SnapshotUnits};
use crate::spectrum::PowerSpectrum;
use crate::units::RHO_CRIT_MSUN_H_PER_MPC_H3;

/// Invalid demo-universe parameters.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SynthError {
    /// A parameter is out of range; the message names it.
    #[error("invalid synth parameter {field}: {detail}")]
    Invalid {
        /// Parameter name.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
}

/// Everything that defines a demo universe.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SynthParams {
    /// Particles per side N (N³ particles).
    pub grid: usize,
    /// Comoving box side, Mpc/h.
    pub box_mpc_h: f64,
    /// Seed of the white noise.
    pub seed: u64,
    /// Redshift of the initial conditions.
    pub z_init: f64,
    /// Output redshifts (any order; `z_init` itself may be one of them).
    pub outputs_z: Vec<f64>,
    /// PM mesh cells per side (default 2N).
    pub mesh: usize,
    /// Largest step in ln a.
    pub max_dlna: f64,
    /// Cosmology.
    pub cosmology: Cosmology,
    /// Linear power spectrum at z = 0.
    pub spectrum: PowerSpectrum,
}

impl SynthParams {
    /// The paper's τCDM at `grid`³ particles in a box of side `box_mpc_h`.
    pub fn tau_cdm(grid: usize, box_mpc_h: f64) -> Self {
        Self {
            grid,
            box_mpc_h,
            seed: 20020325,
            z_init: 50.0,
            outputs_z: vec![50.0, 3.0, 1.2, 0.6, 0.2, 0.0],
            mesh: 2 * grid,
            max_dlna: 0.03,
            cosmology: Cosmology::einstein_de_sitter(0.5),
            spectrum: PowerSpectrum::tau_cdm(),
        }
    }

    /// Checks every parameter.
    ///
    /// # Errors
    /// Names the first parameter that is out of range.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |field, detail: &str| {
            Err(SynthError::Invalid {
                field,
                detail: detail.to_string(),
            })
        };
        if self.grid < 2 || self.grid > 2048 {
            return bad("grid", "must be between 2 and 2048");
        }
        if !(self.box_mpc_h.is_finite() && self.box_mpc_h > 0.0) {
            return bad("box_mpc_h", "must be positive");
        }
        if !(self.z_init.is_finite() && self.z_init > 0.0) {
            return bad("z_init", "must be positive");
        }
        if self.outputs_z.is_empty() {
            return bad("outputs_z", "needs at least one output");
        }
        if self
            .outputs_z
            .iter()
            .any(|z| !z.is_finite() || *z < 0.0 || *z > self.z_init)
        {
            return bad("outputs_z", "every output must lie in [0, z_init]");
        }
        if self.mesh < 2 || self.mesh > 4096 {
            return bad("mesh", "must be between 2 and 4096");
        }
        if !(self.max_dlna.is_finite() && self.max_dlna > 0.0 && self.max_dlna <= 0.5) {
            return bad("max_dlna", "must be in (0, 0.5]");
        }
        Ok(())
    }

    /// Mass of one particle, M☉/h: Ω_m ρ_crit (L/N)³.
    pub fn particle_mass_msun_h(&self) -> f64 {
        self.cosmology.omega_m
            * RHO_CRIT_MSUN_H_PER_MPC_H3
            * (self.box_mpc_h / self.grid as f64).powi(3)
    }

    /// The PM force-resolution scale recorded as the run's softening: one mesh cell, L/mesh
    /// (Mpc/h comoving). Below it the mesh force falls short of Newton's law, roughly as a
    /// Plummer force of that length does.
    pub fn softening_mpc_h(&self) -> f64 {
        self.box_mpc_h / self.mesh as f64
    }

    /// Output redshifts sorted from the earliest (highest z) to the latest, duplicates removed.
    pub fn sorted_outputs(&self) -> Vec<f64> {
        let mut z = self.outputs_z.clone();
        z.sort_by(|a, b| b.total_cmp(a));
        z.dedup();
        z
    }
}

/// One output of the run, particles in ID order.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthOutput {
    /// Position in the output list (0 = earliest).
    pub index: usize,
    /// The redshift asked for; the run lands on it exactly.
    pub redshift: f64,
    /// Scale factor 1/(1 + z).
    pub scale_factor: f64,
    /// Comoving positions, Mpc/h.
    pub pos: Vec<[f64; 3]>,
    /// Peculiar velocities, km/s.
    pub vel: Vec<[f64; 3]>,
}

impl SynthOutput {
    /// This output as a snapshot of type-1 particles in internal units, IDs 1..=N³ in lattice
    /// order ([`Snapshot::to_gadget`] writes it in any file units).
    pub fn into_snapshot(self, params: &SynthParams) -> Snapshot {
        let n_part = self.pos.len() as u64;
        Snapshot {
            redshift: self.redshift,
            scale_factor: self.scale_factor,
            box_mpc_h: params.box_mpc_h,
            omega_m: params.cosmology.omega_m,
            omega_lambda: params.cosmology.omega_lambda,
            h: params.cosmology.h,
            particle_type: 1,
            pos: self.pos,
            vel: self.vel,
            ids: (1..=n_part).collect(),
            mass: ParticleMass::Uniform(params.particle_mass_msun_h()),
        }
    }
}

/// A summary of a finished run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunSummary {
    /// PM steps taken.
    pub steps: usize,
    /// Particle mass, M☉/h.
    pub particle_mass_msun_h: f64,
    /// Softening recorded for the run, Mpc/h comoving.
    pub softening_mpc_h: f64,
}

/// Generates the initial conditions and evolves them, calling `on_output` at each output (in
/// time order) and `on_step(done, total)` after each PM step.
///
/// # Errors
/// Invalid parameters, or the first error `on_output` returns.
pub fn run<E: From<SynthError>>(
    params: &SynthParams,
    mut on_output: impl FnMut(SynthOutput) -> Result<(), E>,
    mut on_step: impl FnMut(usize, usize),
) -> Result<RunSummary, E> {
    params.validate()?;
    let n = params.grid;
    let l = params.box_mpc_h;
    let cosmo = &params.cosmology;
    let a_init = 1.0 / (1.0 + params.z_init);
    let spectrum = params.spectrum;
    let delta_k = ic::gaussian_field_k(n, l, params.seed, |k| spectrum.power(k));
    let disp = ic::displacement_from_density(&delta_k, n, l);
    drop(delta_k);

    // Zel'dovich: x = q + D S, v = a ẋ = a H f D S.
    let d = cosmo.growth(a_init);
    let vfac = a_init * cosmo.hubble(a_init) * cosmo.growth_rate(a_init) * d;
    let n_part = n * n * n;
    let [sx, sy, sz] = disp;
    let displacement: Vec<[f64; 3]> = (0..n_part).map(|i| [sx[i], sy[i], sz[i]]).collect();
    drop((sx, sy, sz));
    let pos: Vec<[f64; 3]> = displacement
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let q = ic::lattice_site(i, n, l);
            [0, 1, 2].map(|c| wrap(q[c] + d * s[c], l))
        })
        .collect();
    let vel: Vec<[f64; 3]> = displacement.iter().map(|s| s.map(|c| vfac * c)).collect();
    drop(displacement);

    let outputs_z = params.sorted_outputs();
    let outputs_a: Vec<f64> = outputs_z.iter().map(|z| 1.0 / (1.0 + z)).collect();
    let schedule = pm::step_schedule(a_init, &outputs_a, params.max_dlna);
    let mut solver = pm::PmSolver::new(params.mesh, l, cosmo.omega_m);
    let mut state = pm::PmState::new(a_init, pos, &vel);
    drop(vel);

    let mut next_output = 0;
    let mut emit = |state: &pm::PmState, next_output: &mut usize| -> Result<(), E> {
        while *next_output < outputs_a.len() && outputs_a[*next_output] <= state.a {
            on_output(SynthOutput {
                index: *next_output,
                redshift: outputs_z[*next_output],
                scale_factor: outputs_a[*next_output],
                pos: state.pos.clone(),
                vel: state.velocities(),
            })?;
            *next_output += 1;
        }
        Ok(())
    };
    emit(&state, &mut next_output)?;
    for (s, &a_next) in schedule.iter().enumerate() {
        state.step(&mut solver, cosmo, a_next);
        emit(&state, &mut next_output)?;
        on_step(s + 1, schedule.len());
    }
    Ok(RunSummary {
        steps: schedule.len(),
        particle_mass_msun_h: params.particle_mass_msun_h(),
        softening_mpc_h: params.softening_mpc_h(),
    })
}

/// The description written beside a demo universe's snapshots (`manifest.json`): everything a
/// later analysis needs that Gadget headers do not record.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Parameters of the run.
    pub params: SynthParams,
    /// Units of the snapshot files.
    pub units: SnapshotUnits,
    /// The Gadget particle type holding the particles.
    pub particle_type: usize,
    /// Particle mass, M☉/h.
    pub particle_mass_msun_h: f64,
    /// Plummer-equivalent softening, Mpc/h comoving (see [`SynthParams::softening_mpc_h`]).
    pub softening_mpc_h: f64,
    /// PM steps taken.
    pub steps: usize,
    /// How IDs map to lattice sites.
    pub ids: LatticeIds,
    /// The snapshot files, earliest first.
    pub outputs: Vec<ManifestOutput>,
}

/// The ID ↔ lattice convention of a synthetic run.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatticeIds {
    /// Lattice sites per side.
    pub n_side: usize,
    /// ID of site (0, 0, 0).
    pub first_id: u64,
    /// The formula, spelled out.
    pub rule: String,
    /// Whether sites sit at cell centres ((i + ½)·L/N) rather than at (i·L/N).
    pub half_cell: bool,
}

impl LatticeIds {
    /// The convention [`run`] uses.
    pub fn of(params: &SynthParams) -> Self {
        Self {
            n_side: params.grid,
            first_id: 1,
            rule: "id = 1 + (i*N + j)*N + k, i slowest (x), q = (i, j, k)*L/N".to_string(),
            half_cell: false,
        }
    }
}

/// One snapshot file of a synthetic run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestOutput {
    /// File name, relative to the manifest.
    pub file: String,
    /// Redshift.
    pub redshift: f64,
    /// Scale factor.
    pub scale_factor: f64,
}
