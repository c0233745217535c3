//! A particle-mesh N-body integrator in comoving coordinates.
//!
//! Equations (comoving x in Mpc/h, canonical momentum p = a² dx/dt = a v_pec in km/s, H in
//! km/s per Mpc/h), with the scale factor as the time variable:
//!
//! dx/da = p / (a³ H),   dp/da = −∇ϕ / (a² H),   ∇²ϕ = (3/2) H0² Ω_m δ,
//!
//! where ϕ = a φ is the peculiar potential times a. The leapfrog is kick–drift–kick with the
//! kick and drift factors ∫ da/(a²H) and ∫ da/(a³H) integrated exactly over each step (Quinn
//! et al. 1997), so it stays symplectic for any step spacing.
//!
//! Forces: cloud-in-cell assignment, the continuum Green's function −(3/2)H0²Ω_m/k² with every
//! mode that has a Nyquist component removed, a fourth-order finite-difference gradient of the
//! mesh potential, and cloud-in-cell interpolation. Assignment and interpolation use the same
//! kernel and the gradient operator is antisymmetric, so the total momentum is conserved to
//! rounding.
//!
//! The CIC window is deliberately *not* deconvolved. On the default mesh, twice as fine as the
//! particle lattice, the lattice itself is a density pattern at the mesh Nyquist frequency;
//! a displacement modulates it into side bands just below Nyquist, and dividing by W²(k) there
//! (≈ 1/230 at the corner) turns them into forces far larger than the physical ones. Without
//! deconvolution a plane wave along an axis — whose exact evolution on a lattice is the
//! sheet model's, growing as D — grows within 1 % of D up to a quarter of the particle Nyquist
//! frequency and 4 % at half of it (tested); the cost is a softer force near the mesh scale,
//! which is the PM resolution limit anyway.

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use crate::cosmology::Cosmology;
use crate::field::{Fft3, cic_assign_into, cic_interpolate_vec3, frequency};
use crate::numerics::integrate;
use crate::periodic::wrap;
use crate::units::H0_KMS_PER_MPC_H;

/// The PM force solver on an `m³` mesh. It owns its grids, so a step allocates nothing large.
#[derive(Debug)]
pub struct PmSolver {
    mesh: usize,
    box_size: f64,
    omega_m: f64,
    fft: Fft3,
    /// Per mesh mode, −(3/2)H0²Ω_m / k²: the potential from δ_k.
    green: Vec<f64>,
    density: Vec<f64>,
    potential: Vec<Complex64>,
    fft_buffer: Vec<Complex64>,
    gradient: Vec<[f64; 3]>,
}

impl PmSolver {
    /// A solver for a box of side `box_size` (Mpc/h) on an `mesh³` grid.
    ///
    /// # Panics
    /// If `mesh` is zero.
    pub fn new(mesh: usize, box_size: f64, omega_m: f64) -> Self {
        let fft = Fft3::new(mesh);
        let kf = 2.0 * std::f64::consts::PI / box_size;
        let prefactor = -1.5 * H0_KMS_PER_MPC_H * H0_KMS_PER_MPC_H * omega_m;
        let green = (0..mesh * mesh * mesh)
            .into_par_iter()
            .map(|idx| {
                let (i, j, k) = (idx / (mesh * mesh), (idx / mesh) % mesh, idx % mesh);
                let f = [frequency(i, mesh), frequency(j, mesh), frequency(k, mesh)];
                let k2 = kf * kf * f.iter().map(|&x| (x * x) as f64).sum::<f64>();
                if k2 == 0.0 {
                    return 0.0;
                }
                // Modes with a Nyquist component are their own mirror: drop them (see above).
                if mesh.is_multiple_of(2) && f.iter().any(|&x| x == -(mesh as i64 / 2)) {
                    return 0.0;
                }
                prefactor / k2
            })
            .collect();
        Self {
            mesh,
            box_size,
            omega_m,
            fft,
            green,
            density: Vec::new(),
            potential: Vec::new(),
            fft_buffer: Vec::new(),
            gradient: Vec::new(),
        }
    }

    /// Ω_m the solver was built for.
    pub fn omega_m(&self) -> f64 {
        self.omega_m
    }

    /// The acceleration term −∇ϕ at each particle, in (km/s)² per Mpc/h, written into `acc`.
    ///
    /// The gradient of the mesh potential is the fourth-order central difference
    /// [8(ϕ₊₁ − ϕ₋₁) − (ϕ₊₂ − ϕ₋₂)]/12h (as in GADGET-2's PM): an antisymmetric operator, so
    /// with the same CIC kernel for assignment and interpolation the forces conserve momentum.
    pub fn accelerations(&mut self, pos: &[[f64; 3]], acc: &mut Vec<[f64; 3]>) {
        let m = self.mesh;
        let cells = (m * m * m) as f64;
        cic_assign_into(pos, self.box_size, m, &mut self.density);
        let mean = pos.len() as f64 / cells;
        self.potential.clear();
        self.potential.par_extend(
            self.density
                .par_iter()
                .map(|&r| Complex64::new(r / mean - 1.0, 0.0)),
        );
        self.fft
            .forward_with_buffer(&mut self.potential, &mut self.fft_buffer);
        self.potential
            .par_iter_mut()
            .zip(self.green.par_iter())
            .for_each(|(c, g)| *c *= g / cells);
        self.fft
            .inverse_with_buffer(&mut self.potential, &mut self.fft_buffer);
        // Reuse the density grid for the real potential.
        let phi = &mut self.density;
        phi.par_iter_mut()
            .zip(self.potential.par_iter())
            .for_each(|(p, c)| *p = c.re);
        let phi = &self.density;
        let inv_12h = m as f64 / (12.0 * self.box_size);
        // Neighbour indices at offsets −2, −1, +1, +2, wrapped once here instead of per access.
        let wrap: Vec<[usize; 4]> = (0..m)
            .map(|i| {
                [
                    (i + 2 * m - 2) % m,
                    (i + m - 1) % m,
                    (i + 1) % m,
                    (i + 2) % m,
                ]
            })
            .collect();
        let fd =
            |lo2: f64, lo1: f64, hi1: f64, hi2: f64| -(8.0 * (hi1 - lo1) - (hi2 - lo2)) * inv_12h;
        self.gradient.resize(m * m * m, [0.0; 3]);
        self.gradient
            .par_chunks_mut(m * m)
            .enumerate()
            .for_each(|(i, plane)| {
                let planes = wrap[i].map(|p| &phi[p * m * m..(p + 1) * m * m]);
                let here = &phi[i * m * m..(i + 1) * m * m];
                for j in 0..m {
                    let rows = wrap[j].map(|r| &here[r * m..(r + 1) * m]);
                    let row = &here[j * m..(j + 1) * m];
                    for k in 0..m {
                        let c = j * m + k;
                        let w = &wrap[k];
                        // −∂ϕ/∂x along each axis.
                        plane[c] = [
                            fd(planes[0][c], planes[1][c], planes[2][c], planes[3][c]),
                            fd(rows[0][k], rows[1][k], rows[2][k], rows[3][k]),
                            fd(row[w[0]], row[w[1]], row[w[2]], row[w[3]]),
                        ];
                    }
                }
            });
        acc.resize(pos.len(), [0.0; 3]);
        let grad = &self.gradient;
        acc.par_iter_mut()
            .zip(pos.par_iter())
            .for_each(|(a, x)| *a = cic_interpolate_vec3(grad, m, self.box_size, x));
    }
}

/// ∫_{a1}^{a2} da / (a² H(a)): the kick factor, in (Mpc/h)/(km/s).
pub fn kick_factor(cosmo: &Cosmology, a1: f64, a2: f64) -> f64 {
    integrate(|a| 1.0 / (a * a * cosmo.hubble(a)), a1, a2, 1e-13).value
}

/// ∫_{a1}^{a2} da / (a³ H(a)): the drift factor, in (Mpc/h)/(km/s).
pub fn drift_factor(cosmo: &Cosmology, a1: f64, a2: f64) -> f64 {
    integrate(|a| 1.0 / (a * a * a * cosmo.hubble(a)), a1, a2, 1e-13).value
}

/// Particle state of the integrator.
#[derive(Debug, Clone)]
pub struct PmState {
    /// Current scale factor.
    pub a: f64,
    /// Comoving positions, Mpc/h, wrapped into [0, box).
    pub pos: Vec<[f64; 3]>,
    /// Canonical momenta p = a v_pec, km/s.
    pub mom: Vec<[f64; 3]>,
    acc: Vec<[f64; 3]>,
    acc_valid: bool,
}

impl PmState {
    /// A state at scale factor `a` with peculiar velocities `vel` (km/s).
    pub fn new(a: f64, pos: Vec<[f64; 3]>, vel: &[[f64; 3]]) -> Self {
        let mom = vel.iter().map(|v| [a * v[0], a * v[1], a * v[2]]).collect();
        Self {
            a,
            pos,
            mom,
            acc: Vec::new(),
            acc_valid: false,
        }
    }

    /// Peculiar velocities v = p/a, km/s.
    pub fn velocities(&self) -> Vec<[f64; 3]> {
        let inv = 1.0 / self.a;
        self.mom
            .par_iter()
            .map(|p| [p[0] * inv, p[1] * inv, p[2] * inv])
            .collect()
    }

    /// One kick–drift–kick step from the current a to `a_next`.
    pub fn step(&mut self, solver: &mut PmSolver, cosmo: &Cosmology, a_next: f64) {
        let a0 = self.a;
        let a_half = (a0 * a_next).sqrt();
        if !self.acc_valid {
            solver.accelerations(&self.pos, &mut self.acc);
        }
        let k1 = kick_factor(cosmo, a0, a_half);
        kick(&mut self.mom, &self.acc, k1);
        let d = drift_factor(cosmo, a0, a_next);
        let box_size = solver.box_size;
        self.pos
            .par_iter_mut()
            .zip(self.mom.par_iter())
            .for_each(|(x, p)| {
                for dim in 0..3 {
                    x[dim] = wrap(x[dim] + p[dim] * d, box_size);
                }
            });
        solver.accelerations(&self.pos, &mut self.acc);
        self.acc_valid = true;
        let k2 = kick_factor(cosmo, a_half, a_next);
        kick(&mut self.mom, &self.acc, k2);
        self.a = a_next;
    }
}

fn kick(mom: &mut [[f64; 3]], acc: &[[f64; 3]], factor: f64) {
    mom.par_iter_mut().zip(acc.par_iter()).for_each(|(p, g)| {
        for d in 0..3 {
            p[d] += g[d] * factor;
        }
    });
}

/// The scale factors of the steps from `a_start` through every output (ascending), with at most
/// `max_dlna` in ln a per step; every output is hit exactly.
pub fn step_schedule(a_start: f64, outputs: &[f64], max_dlna: f64) -> Vec<f64> {
    let mut steps = Vec::new();
    let mut a = a_start;
    for &target in outputs {
        if target <= a {
            continue;
        }
        let n = ((target / a).ln() / max_dlna).ceil().max(1.0) as usize;
        let (l0, l1) = (a.ln(), target.ln());
        for s in 1..n {
            steps.push((l0 + (l1 - l0) * s as f64 / n as f64).exp());
        }
        steps.push(target);
        a = target;
    }
    steps
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_factors_match_einstein_de_sitter_closed_forms() {
        // With H = H0 a^{-3/2}: ∫ da/(a²H) = 2(√a2 − √a1)/H0, ∫ da/(a³H) = 2(1/√a1 − 1/√a2)/H0.
        let c = Cosmology::einstein_de_sitter(0.5);
        let (a1, a2): (f64, f64) = (0.02, 0.3);
        let h0 = H0_KMS_PER_MPC_H;
        let k = 2.0 * (a2.sqrt() - a1.sqrt()) / h0;
        let d = 2.0 * (1.0 / a1.sqrt() - 1.0 / a2.sqrt()) / h0;
        assert!((kick_factor(&c, a1, a2) / k - 1.0).abs() < 1e-12);
        assert!((drift_factor(&c, a1, a2) / d - 1.0).abs() < 1e-12);
    }

    #[test]
    fn schedule_lands_on_outputs() {
        let outs = [1.0 / 51.0, 0.25, 0.5, 1.0];
        let s = step_schedule(1.0 / 51.0, &outs, 0.05);
        for o in &outs[1..] {
            assert!(s.contains(o));
        }
        assert!(
            s.windows(2)
                .all(|w| w[1] > w[0] && (w[1] / w[0]).ln() <= 0.05 + 1e-12)
        );
        assert_eq!(*s.last().unwrap(), 1.0);
    }

    #[test]
    fn two_particles_attract_along_their_separation() {
        let mut solver = PmSolver::new(16, 10.0, 1.0);
        let pos = vec![[4.0, 5.0, 5.0], [6.0, 5.0, 5.0]];
        let mut acc = Vec::new();
        solver.accelerations(&pos, &mut acc);
        assert!(acc[0][0] > 0.0 && acc[1][0] < 0.0);
        assert!((acc[0][0] + acc[1][0]).abs() < 1e-9 * acc[0][0].abs());
        assert!(acc[0][1].abs() < 1e-9 * acc[0][0].abs());
    }
}
