//! Simulation snapshots: the on-disk formats (over `Read + Seek` streams, never paths) and the
//! [`Snapshot`] in internal units that the rest of the core works with.
//!
//! Units are simulation metadata, not something a Gadget header records: the caller says what
//! the file's length and mass units are ([`SnapshotUnits`]), and [`Snapshot::from_gadget`]
//! converts once, here, to Mpc/h, km/s (peculiar) and M☉/h.

pub mod ahf;
pub mod fof_tab;
pub mod gadget;
pub mod hbt;
pub mod ids;
pub mod lattice;
mod records;
pub mod rockstar;
pub mod rockstar_ascii;
pub mod values;
pub mod velociraptor;

use rayon::prelude::*;
use thiserror::Error;

use crate::periodic::wrap;

pub use gadget::{Endian, Format, GadgetFile, Header, Layout};
pub use lattice::{LatticeCheck, LatticeConvention, LatticeOrder};

/// Everything that can be wrong with a snapshot. Messages name the block and byte offset.
#[derive(Debug, Error)]
pub enum SnapshotError {
    /// The underlying stream failed (other than by ending early).
    #[error("I/O error at byte {offset}: {source}")]
    Io {
        /// Byte offset in the file where the read was attempted.
        offset: u64,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file ends inside a record.
    #[error(
        "truncated file: block {block} needs {needed} bytes at byte {offset}, file ends earlier"
    )]
    Truncated {
        /// Block label (HEAD, POS, VEL, ID, MASS, …).
        block: String,
        /// Byte offset where the block (or its marker) starts.
        offset: u64,
        /// Bytes needed.
        needed: u64,
    },
    /// The stream is not a Gadget format 1 or 2 file.
    #[error("not a Gadget snapshot: {0}")]
    NotGadget(String),
    /// The stream is not a Rockstar binary halo file, or one that lies about its contents.
    #[error("not a readable Rockstar halo file: {0}")]
    NotRockstar(String),
    /// The file is not one of a halo finder's (AHF, VELOCIraptor, HBT+) that lists members by
    /// particle ID, or one that lies about its contents.
    #[error("not a readable {finder} file: {detail}")]
    NotFinder {
        /// The finder whose file it was taken for.
        finder: &'static str,
        /// What is wrong, naming the line, column or dataset.
        detail: String,
    },
    /// The stream is not a GADGET-4 FoF/SUBFIND catalogue (`fof_subhalo_tab`).
    #[error("not a GADGET-4 group catalogue: {0}")]
    NotCatalogue(String),
    /// A record's leading and trailing markers differ, or a block has the wrong size.
    #[error("corrupt block {block} at byte {offset}: {detail}")]
    Corrupt {
        /// Block label.
        block: String,
        /// Byte offset of the block's record.
        offset: u64,
        /// What is wrong.
        detail: String,
    },
    /// The parts of a multi-file snapshot disagree, or are missing.
    #[error("inconsistent multi-file snapshot: {0}")]
    Inconsistent(String),
    /// The header holds an impossible value (negative box, a > 1 …).
    #[error("invalid header field {field}: {detail}")]
    InvalidHeader {
        /// Header field name.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// A particle's position, velocity or mass cannot be right (not finite, outside the box,
    /// not > 0): see [`values`].
    #[error("{block}: particle {index}{}: {detail}", .id.map(|id| format!(" (ID {id})")).unwrap_or_default())]
    BadParticle {
        /// Block (POS, VEL, MASS) or dataset (`PartType1/Coordinates`) holding the value.
        block: String,
        /// Index of the particle in the block (file order; an HDF5 dataset's row).
        index: u64,
        /// Its ID, when it could be read.
        id: Option<u64>,
        /// What is wrong, naming the field (`position x is NaN`).
        detail: String,
    },
    /// A format-2 file lacks a block it needs (it may have been cut at a block boundary).
    #[error("block {block} not found (the file ends at byte {offset})")]
    MissingBlock {
        /// Block label.
        block: String,
        /// Length of the file, where the search ended.
        offset: u64,
    },
    /// Data handed to a writer or converter cannot be represented (arrays that disagree with
    /// the header, an ID too large for 32 bits, a particle type out of range …).
    #[error("invalid snapshot data: {0}")]
    Invalid(String),
    /// The particle type asked for has no particles in the snapshot.
    #[error("particle type {particle_type} has no particles (npart = {npart:?})")]
    NoParticles {
        /// The type asked for.
        particle_type: usize,
        /// The counts per type that were found.
        npart: [u64; 6],
    },
}

/// How a file's numbers map to internal units: simulation metadata, since a Gadget header does
/// not record its units.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SnapshotUnits {
    /// One file length unit in Mpc/h (Gadget's default kpc/h: 0.001).
    pub length_mpc_h: f64,
    /// One file mass unit in M☉/h (Gadget's default: 1e10).
    pub mass_msun_h: f64,
    /// One file velocity unit in km/s (Gadget's default: 1).
    pub velocity_kms: f64,
    /// What the stored velocity is.
    pub velocity: VelocityConvention,
}

/// What a snapshot's velocity block holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocityConvention {
    /// Gadget's cosmological convention u = v_pec/√a.
    GadgetSqrtA,
    /// Peculiar velocity v_pec itself.
    Peculiar,
}

impl Default for SnapshotUnits {
    fn default() -> Self {
        Self {
            length_mpc_h: 1e-3,
            mass_msun_h: 1e10,
            velocity_kms: 1.0,
            velocity: VelocityConvention::GadgetSqrtA,
        }
    }
}

/// Particle masses of the selected type, M☉/h.
#[derive(Debug, Clone, PartialEq)]
pub enum ParticleMass {
    /// Every particle has this mass (from the header's mass table).
    Uniform(f64),
    /// One mass per particle (from the MASS block), in particle order.
    PerParticle(Vec<f64>),
}

/// One snapshot of one particle type in internal units: comoving Mpc/h, peculiar km/s, M☉/h.
/// Particles are in file order (not sorted by ID).
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Redshift from the header (the truth; a label is the user's).
    pub redshift: f64,
    /// Scale factor from the header.
    pub scale_factor: f64,
    /// Comoving box side, Mpc/h.
    pub box_mpc_h: f64,
    /// Ω_m from the header.
    pub omega_m: f64,
    /// Ω_Λ from the header.
    pub omega_lambda: f64,
    /// h from the header.
    pub h: f64,
    /// The particle type selected (Gadget type 0–5; dark matter is 1).
    pub particle_type: usize,
    /// Comoving positions, Mpc/h, wrapped into [0, box).
    pub pos: Vec<[f64; 3]>,
    /// Peculiar velocities, km/s.
    pub vel: Vec<[f64; 3]>,
    /// Particle IDs.
    pub ids: Vec<u64>,
    /// Masses.
    pub mass: ParticleMass,
}

/// What a snapshot's header says, without its particles: enough to give every snapshot its role
/// and check the snapshots against each other before any particle is read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SnapshotMeta {
    /// Redshift from the header.
    pub redshift: f64,
    /// Scale factor from the header.
    pub scale_factor: f64,
    /// Comoving box side, Mpc/h.
    pub box_mpc_h: f64,
    /// Ω_m from the header.
    pub omega_m: f64,
    /// Ω_Λ from the header.
    pub omega_lambda: f64,
    /// h from the header.
    pub h: f64,
    /// The particle type selected.
    pub particle_type: usize,
    /// The number of particles of that type in the whole snapshot (every part).
    pub n_particles: usize,
}

impl SnapshotUnits {
    /// Checks that every factor is finite and positive.
    ///
    /// # Errors
    /// [`SnapshotError::Invalid`] naming the bad factor.
    pub fn validate(&self) -> Result<(), SnapshotError> {
        for (name, v) in [
            ("length_mpc_h", self.length_mpc_h),
            ("mass_msun_h", self.mass_msun_h),
            ("velocity_kms", self.velocity_kms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SnapshotError::Invalid(format!(
                    "unit {name} = {v} is not a positive number"
                )));
            }
        }
        Ok(())
    }

    /// Factor taking a stored velocity (file units) to peculiar km/s at scale factor `a`.
    pub fn velocity_factor(&self, a: f64) -> f64 {
        match self.velocity {
            VelocityConvention::GadgetSqrtA => self.velocity_kms * a.sqrt(),
            VelocityConvention::Peculiar => self.velocity_kms,
        }
    }
}

impl Snapshot {
    /// Converts one particle type of a (combined) Gadget file to internal units: positions in
    /// comoving Mpc/h wrapped into [0, box), peculiar velocities in km/s, masses in M☉/h.
    ///
    /// # Errors
    /// [`SnapshotError::Invalid`] for a type outside 0–5, bad units or arrays that disagree with
    /// the header; [`SnapshotError::InvalidHeader`] for an impossible header;
    /// [`SnapshotError::NoParticles`] when the type is absent.
    pub fn from_gadget(
        file: GadgetFile,
        units: &SnapshotUnits,
        particle_type: usize,
    ) -> Result<Snapshot, SnapshotError> {
        if particle_type >= 6 {
            return Err(SnapshotError::Invalid(format!(
                "particle type {particle_type} is not one of Gadget's 0–5"
            )));
        }
        units.validate()?;
        let h = &file.header;
        h.validate()?;
        file.check_lengths()?;
        if h.npart[particle_type] == 0 {
            return Err(SnapshotError::NoParticles {
                particle_type,
                npart: h.npart.map(u64::from),
            });
        }
        let range = h.type_offsets()[particle_type]..h.type_offsets()[particle_type + 1];
        let a = h.time;
        let box_mpc_h = h.box_size * units.length_mpc_h;
        let lf = units.length_mpc_h;
        let vf = units.velocity_factor(a);
        // Take the selected type's slice out of the file's arrays; when it is the whole file
        // (a pure N-body snapshot) the conversion reuses the allocations, so reading a large
        // snapshot does not need its particle data twice.
        let whole = range.start == 0 && range.end == file.ids.len();
        let GadgetFile {
            header,
            pos,
            vel,
            ids,
            masses,
        } = file;
        let h = &header;
        let take = |v: Vec<[f64; 3]>| if whole { v } else { v[range.clone()].to_vec() };
        let mut pos = take(pos);
        pos.par_iter_mut()
            .for_each(|p| *p = p.map(|x| wrap(x * lf, box_mpc_h)));
        let mut vel = take(vel);
        vel.par_iter_mut().for_each(|v| *v = v.map(|u| u * vf));
        let ids = if whole {
            ids
        } else {
            ids[range.clone()].to_vec()
        };
        let mass = if h.mass[particle_type] > 0.0 {
            ParticleMass::Uniform(h.mass[particle_type] * units.mass_msun_h)
        } else {
            let start: usize = (0..particle_type)
                .filter(|&t| h.mass[t] == 0.0)
                .map(|t| h.npart[t] as usize)
                .sum();
            ParticleMass::PerParticle(
                masses[start..start + range.len()]
                    .iter()
                    .map(|m| m * units.mass_msun_h)
                    .collect(),
            )
        };
        Ok(Snapshot {
            redshift: h.redshift,
            scale_factor: a,
            box_mpc_h,
            omega_m: h.omega0,
            omega_lambda: h.omega_lambda,
            h: h.hubble_param,
            particle_type,
            pos,
            vel,
            ids,
            mass,
        })
    }

    /// The inverse of [`Snapshot::from_gadget`]: a single file (`num_files = 1`) holding these
    /// particles in slot `particle_type` (clamped to 5), in the file units given. A uniform mass
    /// goes to the header's mass table, per-particle masses to the MASS block. Flags and the
    /// header tail are zero. Counts beyond 2³² − 1 are not representable and saturate.
    pub fn to_gadget(&self, units: &SnapshotUnits) -> GadgetFile {
        let t = self.particle_type.min(5);
        let n = self.ids.len();
        let mut npart = [0u32; 6];
        npart[t] = u32::try_from(n).unwrap_or(u32::MAX);
        let mut npart_total = [0u64; 6];
        npart_total[t] = n as u64;
        let mut mass = [0.0; 6];
        let masses = match &self.mass {
            // A zero table entry means "see the MASS block", so a uniform zero mass goes there.
            ParticleMass::Uniform(m) if *m == 0.0 => vec![0.0; n],
            ParticleMass::Uniform(m) => {
                mass[t] = m / units.mass_msun_h;
                Vec::new()
            }
            ParticleMass::PerParticle(v) => v.iter().map(|m| m / units.mass_msun_h).collect(),
        };
        let lf = units.length_mpc_h;
        let vf = units.velocity_factor(self.scale_factor);
        GadgetFile {
            header: Header {
                npart,
                mass,
                time: self.scale_factor,
                redshift: self.redshift,
                flag_sfr: 0,
                flag_feedback: 0,
                npart_total,
                flag_cooling: 0,
                num_files: 1,
                box_size: self.box_mpc_h / lf,
                omega0: self.omega_m,
                omega_lambda: self.omega_lambda,
                hubble_param: self.h,
                tail: vec![0; gadget::TAIL_BYTES],
            },
            pos: self.pos.iter().map(|p| p.map(|x| x / lf)).collect(),
            vel: self.vel.iter().map(|v| v.map(|u| u / vf)).collect(),
            ids: self.ids.clone(),
            masses,
        }
    }

    /// The header's values and the number of particles held.
    pub fn meta(&self) -> SnapshotMeta {
        SnapshotMeta {
            redshift: self.redshift,
            scale_factor: self.scale_factor,
            box_mpc_h: self.box_mpc_h,
            omega_m: self.omega_m,
            omega_lambda: self.omega_lambda,
            h: self.h,
            particle_type: self.particle_type,
            n_particles: self.n_particles(),
        }
    }

    /// A snapshot of the header `meta` holding no particle: one whose particles are not read,
    /// or are held elsewhere.
    pub fn without_particles(meta: &SnapshotMeta) -> Snapshot {
        Snapshot {
            redshift: meta.redshift,
            scale_factor: meta.scale_factor,
            box_mpc_h: meta.box_mpc_h,
            omega_m: meta.omega_m,
            omega_lambda: meta.omega_lambda,
            h: meta.h,
            particle_type: meta.particle_type,
            pos: Vec::new(),
            vel: Vec::new(),
            ids: Vec::new(),
            mass: ParticleMass::Uniform(0.0),
        }
    }

    /// Keeps the particles `i` with `slots[i] < k`, moved to position `slots[i]`, and frees
    /// the memory of the others. The kept slots must be 0..k, each once.
    ///
    /// # Panics
    /// When `slots` is not one entry per particle, or the arrays disagree in length.
    pub fn gather(&mut self, slots: &[u32], k: usize) {
        fn gather_vec<T: Copy + Default + Send + Sync>(v: &mut Vec<T>, slots: &[u32], k: usize) {
            assert_eq!(v.len(), slots.len(), "one slot per particle");
            let mut out = vec![T::default(); k];
            for (x, &slot) in v.iter().zip(slots) {
                if let Some(o) = out.get_mut(slot as usize) {
                    *o = *x;
                }
            }
            *v = out;
        }
        gather_vec(&mut self.pos, slots, k);
        gather_vec(&mut self.vel, slots, k);
        gather_vec(&mut self.ids, slots, k);
        if let ParticleMass::PerParticle(m) = &mut self.mass {
            gather_vec(m, slots, k);
        }
    }

    /// Number of particles.
    pub fn n_particles(&self) -> usize {
        self.ids.len()
    }

    /// Mass of particle `i`, M☉/h.
    ///
    /// # Panics
    /// When masses are per particle and `i` is out of range.
    pub fn particle_mass(&self, i: usize) -> f64 {
        match &self.mass {
            ParticleMass::Uniform(m) => *m,
            ParticleMass::PerParticle(v) => v[i],
        }
    }

    /// Total mass of the particles, M☉/h.
    pub fn total_mass(&self) -> f64 {
        match &self.mass {
            ParticleMass::Uniform(m) => m * self.ids.len() as f64,
            ParticleMass::PerParticle(v) => v.iter().sum(),
        }
    }

    /// Whether the IDs follow an N-GenIC-style lattice, and how far particles are from their
    /// lattice sites (see [`lattice::check_lattice`]).
    pub fn lattice(&self) -> Option<LatticeCheck> {
        lattice::check_lattice(&self.pos, &self.ids, self.box_mpc_h)
    }
}
