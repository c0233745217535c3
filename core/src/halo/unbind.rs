//! Iterative removal of unbound particles (Porciani, Dekel & Hoffman 2002, §3): in the current
//! centre-of-mass frame compute every particle's energy, remove the most unbound one, recompute,
//! and repeat until none is unbound; a removed particle re-enters when it is bound again.

use thiserror::Error;

use crate::progress::{Cancelled, Progress};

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
    /// Barnes–Hut opening angle θ (a node of size s at distance d is used whole when s/d < θ).
    pub opening_angle: f64,
}

/// The epoch at which energies are evaluated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Epoch {
    /// Scale factor.
    pub scale_factor: f64,
    /// H(a) in km/s per Mpc/h.
    pub hubble: f64,
}

/// The outcome of unbinding one group.
#[derive(Debug, Clone, PartialEq)]
pub struct Unbound {
    /// Indices (into the group's arrays) of the bound particles, ascending.
    pub bound: Vec<usize>,
    /// Removal and re-entry steps taken.
    pub iterations: usize,
}

/// Unbinds one group. `pos` are the members' comoving positions already unwrapped around the
/// group (contiguous, no periodic images needed), `vel` their peculiar velocities (km/s) and
/// `mass` their masses (M☉/h). Energies are physical: separations a·Δx, softening a·ε,
/// G = [`crate::units::G`].
///
/// # Errors
/// Mismatched lengths, non-finite values, a non-positive softening, scale factor or opening
/// angle, or cancellation.
pub fn unbind_group(
    pos: &[[f64; 3]],
    vel: &[[f64; 3]],
    mass: &[f64],
    epoch: Epoch,
    params: &UnbindParams,
    progress: &dyn Progress,
) -> Result<Unbound, UnbindError> {
    let _ = (pos, vel, mass, epoch, params, progress);
    todo!()
}
