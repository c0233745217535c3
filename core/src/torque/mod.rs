//! Tidal-torque theory (§2 and §4 of the paper): the Lagrangian tensors of a proto-halo, the
//! least-squares deformation tensor of its initial velocities, and the predicted spin.
//!
//! # Sign and prefactor
//! For a proto-halo whose particles move with the linear Taylor expansion of the velocity field
//! about its centre of mass, v′ = 𝒟 q′ + ½ 𝒟⁽³⁾ q′ q′, the angular momentum L = a Σ m q′ × v′ is
//!
//! L_i = a ε_ijk 𝒟_kl I_lj + ½ a ε_ijk 𝒟⁽³⁾_klm I⁽³⁾_lmj,
//!
//! with I_lj = Σ m q′_l q′_j and I⁽³⁾_lmj = Σ m q′_l q′_m q′_j: the derivation is
//! (q′ × 𝒟q′)_i = ε_ijk q′_j 𝒟_kl q′_l, summed over particles. The paper's eq. 9 writes the
//! indices of 𝒟 and I the other way round, which flips the sign; the tests pin the form above
//! against the direct sum for an exactly linear flow.

pub mod protohalo;
pub mod tensors;
pub mod tophat;
