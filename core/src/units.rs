//! The internal unit system and physical constants.
//!
//! Lengths are comoving Mpc/h, velocities peculiar km/s, masses M☉/h and times Gyr (or units of
//! the present age t0). Snapshot readers convert to these units once, at the edge.

/// Newton's constant in Mpc (km/s)² M☉⁻¹. With lengths in Mpc/h and masses in M☉/h the factors
/// of h cancel, so the same number applies in the internal units.
pub const G: f64 = 4.30091e-9;

/// The Hubble constant in km/s per Mpc/h: H0 = 100 h km/s/Mpc.
pub const H0_KMS_PER_MPC_H: f64 = 100.0;

/// 1/(100 km/s/Mpc) in Gyr, so the Hubble time is `HUBBLE_TIME_GYR_H / h` Gyr.
pub const HUBBLE_TIME_GYR_H: f64 = 9.777_922_216_807_891;

/// Critical density today for H0 = 100 h km/s/Mpc, in M☉/h per (Mpc/h)³: 3 H0² / (8π G).
pub const RHO_CRIT_MSUN_H_PER_MPC_H3: f64 =
    3.0 * H0_KMS_PER_MPC_H * H0_KMS_PER_MPC_H / (8.0 * std::f64::consts::PI * G);
