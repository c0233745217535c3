//! Proto-haloes (§4): a halo's particles traced back to their Lagrangian positions and to any
//! snapshot, with the Lagrangian tensors and the true spin.

use crate::periodic::{unwrap_around, wrap};

use super::tensors::{Mat3, Tensor3, inertia, third_moment};

/// The Lagrangian description of one proto-halo.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtoHalo {
    /// Mass-weighted mean Lagrangian position q̄, wrapped into the box (Mpc/h).
    pub q_bar: [f64; 3],
    /// q′ = q − q̄ per member, with the periodic images chosen around the first member.
    pub q_rel: Vec<[f64; 3]>,
    /// Inertia tensor I_ij = Σ m q′_i q′_j, M☉/h (Mpc/h)².
    pub inertia: Mat3,
    /// Third moment I⁽³⁾_ijk = Σ m q′_i q′_j q′_k, M☉/h (Mpc/h)³.
    pub third_moment: Tensor3,
}

/// The mass-weighted mean of `v`; `NaN` components for zero total mass.
pub fn mass_weighted_mean(v: &[[f64; 3]], mass: &[f64]) -> [f64; 3] {
    let total: f64 = mass.iter().sum();
    [0, 1, 2].map(|d| v.iter().zip(mass).map(|(p, m)| m * p[d]).sum::<f64>() / total)
}

/// Positions relative to their mass-weighted mean after unwrapping around the first one, and
/// that mean (unwrapped). Put the member with the lowest ID first for a reproducible choice of
/// periodic images; any choice gives the same result for a group smaller than half the box.
pub fn centred(pos: &[[f64; 3]], mass: &[f64], box_size: f64) -> ([f64; 3], Vec<[f64; 3]>) {
    let Some(first) = pos.first() else {
        return ([0.0; 3], Vec::new());
    };
    let unwrapped = unwrap_around(pos, first, box_size);
    let mean = mass_weighted_mean(&unwrapped, mass);
    let rel = unwrapped
        .iter()
        .map(|p| [0, 1, 2].map(|d| p[d] - mean[d]))
        .collect();
    (mean, rel)
}

/// The offsets (x′, v′) of particles from their mass-weighted mean position (periodic images
/// unwrapped as by [`centred`]) and mean velocity: what eq. 13 fits v′ = 𝒟 x′ to.
pub fn phase_space_offsets(
    pos: &[[f64; 3]],
    vel: &[[f64; 3]],
    mass: &[f64],
    box_size: f64,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let (_, x_rel) = centred(pos, mass, box_size);
    let v_mean = mass_weighted_mean(vel, mass);
    let v_rel = vel
        .iter()
        .map(|v| [0, 1, 2].map(|d| v[d] - v_mean[d]))
        .collect();
    (x_rel, v_rel)
}

/// L = a Σ m x′ × v′ of contiguous comoving positions `pos` (no periodic images) and peculiar
/// velocities `vel`, with x′ and v′ relative to the mass-weighted means: M☉/h · Mpc/h · km/s.
pub fn spin_about_mean(
    pos: &[[f64; 3]],
    vel: &[[f64; 3]],
    mass: &[f64],
    scale_factor: f64,
) -> [f64; 3] {
    let x_mean = mass_weighted_mean(pos, mass);
    let v_mean = mass_weighted_mean(vel, mass);
    let mut l = [0.0; 3];
    for ((p, v), m) in pos.iter().zip(vel).zip(mass) {
        let x = [0, 1, 2].map(|d| p[d] - x_mean[d]);
        let u = [0, 1, 2].map(|d| v[d] - v_mean[d]);
        l[0] += m * (x[1] * u[2] - x[2] * u[1]);
        l[1] += m * (x[2] * u[0] - x[0] * u[2]);
        l[2] += m * (x[0] * u[1] - x[1] * u[0]);
    }
    l.map(|c| scale_factor * c)
}

impl ProtoHalo {
    /// The proto-halo of members at Lagrangian positions `q` with masses `mass`.
    pub fn new(q: &[[f64; 3]], mass: &[f64], box_size: f64) -> Self {
        let (mean, q_rel) = centred(q, mass, box_size);
        Self {
            q_bar: mean.map(|c| wrap(c, box_size)),
            inertia: inertia(&q_rel, mass),
            third_moment: third_moment(&q_rel, mass),
            q_rel,
        }
    }
}

/// The true angular momentum L = a Σ m x′ × v′ (x′ comoving about the centre of mass, v′ peculiar
/// about the mean), M☉/h · Mpc/h · km/s, of members at positions `pos` with velocities `vel`;
/// periodic images are chosen around the first member.
pub fn true_spin(
    pos: &[[f64; 3]],
    vel: &[[f64; 3]],
    mass: &[f64],
    scale_factor: f64,
    box_size: f64,
) -> [f64; 3] {
    let Some(first) = pos.first() else {
        return [0.0; 3];
    };
    spin_about_mean(
        &unwrap_around(pos, first, box_size),
        vel,
        mass,
        scale_factor,
    )
}

/// The linear growing-mode velocity induced at each member by the softened self-gravity of the
/// others, v = 2f/(3Ω_m(a)H(a)) g with g the peculiar acceleration G Σ m_j a·Δx/|a·Δx|² …
/// (physical separations a·Δx, Plummer softening a·ε; 2g/(3H) in Einstein–de Sitter), in km/s.
/// `pos` are comoving positions already centred (no periodic images needed); `velocity_per_g` is
/// 2f/(3Ω_m H) in (km/s)/((km/s)² per Mpc/h), i.e. Mpc/h per km/s.
///
/// The fit-external method subtracts this at the particles' positions x minus the same at their
/// Lagrangian positions q, as the paper does. On a lattice that difference leaves out the
/// on-site background term (4π/3)Gρ̄aS — one third of the self-induced velocity — exactly as
/// the paper's recipe does; the recipe is kept so that results compare with the paper's.
pub fn self_gravity_velocity(
    pos: &[[f64; 3]],
    mass: &[f64],
    scale_factor: f64,
    softening: f64,
    velocity_per_g: f64,
) -> Vec<[f64; 3]> {
    use rayon::prelude::*;
    let a = scale_factor;
    let eps2 = (a * softening).powi(2);
    pos.par_iter()
        .enumerate()
        .map(|(i, xi)| {
            let mut g = [0.0; 3];
            for (j, (xj, &m)) in pos.iter().zip(mass).enumerate() {
                if i == j {
                    continue;
                }
                let d = [0, 1, 2].map(|k| a * (xj[k] - xi[k]));
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + eps2;
                let w = crate::units::G * m / (r2 * r2.sqrt());
                for k in 0..3 {
                    g[k] += w * d[k];
                }
            }
            g.map(|c| velocity_per_g * c)
        })
        .collect()
}
