//! Simulation snapshots: the on-disk formats (over `Read + Seek` streams, never paths) and the
//! [`Snapshot`] in internal units that the rest of the core works with.
//!
//! Units are simulation metadata, not something a Gadget header records: the caller says what
//! the file's length and mass units are ([`SnapshotUnits`]), and [`Snapshot::from_gadget`]
//! converts once, here, to Mpc/h, km/s (peculiar) and M☉/h.

pub mod gadget;

use thiserror::Error;

pub use gadget::{Endian, Format, GadgetFile, Header, Layout};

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
    #[error("truncated file: block {block} needs {needed} bytes at byte {offset}, file ends earlier")]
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
