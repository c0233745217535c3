//! The shear (deformation) tensor of each method (§4), the one place that says where a
//! method's tensor comes from: the top-hat one from the smoothed IC displacement field at the
//! proto-halo's centre, the fitted ones from the halo's own IC particles (eq. 13). Every
//! `match` on [`ShearMethod`] in the pipeline is here, so a new method is a new arm in each.

use crate::torque::protohalo::self_gravity_velocity;
use crate::torque::tensors::{Mat3, fit_symmetric_deformation};
use crate::torque::tophat::SmoothedDerivatives;

use super::spec::ShearMethod;

/// Whether the method's tensor comes from the smoothed IC displacement field.
pub(super) fn smooths_the_field(method: ShearMethod) -> bool {
    match method {
        ShearMethod::Tophat => true,
        ShearMethod::FitTotal | ShearMethod::FitExternal => false,
    }
}

/// One halo's IC particles, as the fitted methods see them.
pub(super) struct IcParticles<'a> {
    /// The particles' IC offsets x′ and velocities v′ about the centre of mass.
    pub(super) x_rel: &'a [[f64; 3]],
    pub(super) v_rel: &'a [[f64; 3]],
    /// Their Lagrangian offsets q′.
    pub(super) q_rel: &'a [[f64; 3]],
    pub(super) mass: &'a [f64],
}

/// What the self-gravity velocity of the external fit needs.
#[derive(Debug, Clone, Copy)]
pub(super) struct SelfGravity {
    pub(super) a_ic: f64,
    pub(super) softening: f64,
    /// f / (3/2 Ω_m H) at the IC time, the velocity per unit acceleration.
    pub(super) per_g: f64,
}

/// Whether the method is fitted to the halo's IC particles.
pub(super) fn fits_the_particles(method: ShearMethod) -> bool {
    match method {
        ShearMethod::Tophat => false,
        ShearMethod::FitTotal | ShearMethod::FitExternal => true,
    }
}

/// The tensor of a method fitted to the halo's IC particles; `None` for a method of the field
/// or when the particles do not span three dimensions.
pub(super) fn from_particles(
    method: ShearMethod,
    p: &IcParticles,
    gravity: &SelfGravity,
) -> Option<Mat3> {
    match method {
        ShearMethod::Tophat => None,
        // Eq. 13 relates the velocities to the particles' actual IC offsets x′.
        ShearMethod::FitTotal => fit_symmetric_deformation(p.x_rel, p.v_rel, p.mass),
        ShearMethod::FitExternal => {
            // The paper's recipe: the self-induced velocity at x minus at q.
            let SelfGravity {
                a_ic,
                softening,
                per_g,
            } = *gravity;
            let v_x = self_gravity_velocity(p.x_rel, p.mass, a_ic, softening, per_g);
            let v_q = self_gravity_velocity(p.q_rel, p.mass, a_ic, softening, per_g);
            let v_ext: Vec<[f64; 3]> = p
                .v_rel
                .iter()
                .zip(v_x.iter().zip(&v_q))
                .map(|(v, (sx, sq))| [0, 1, 2].map(|d| v[d] - (sx[d] - sq[d])))
                .collect();
            fit_symmetric_deformation(p.x_rel, &v_ext, p.mass)
        }
    }
}

/// The tensor of a method of the field from the derivatives smoothed at the halo, with
/// `vel_per_disp` the IC velocity per unit displacement; `None` for a fitted method.
pub(super) fn from_field(
    method: ShearMethod,
    smoothed: &SmoothedDerivatives,
    vel_per_disp: f64,
) -> Option<Mat3> {
    match method {
        ShearMethod::Tophat => Some(smoothed.gradient.map(|row| row.map(|v| vel_per_disp * v))),
        ShearMethod::FitTotal | ShearMethod::FitExternal => None,
    }
}
