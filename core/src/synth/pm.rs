//! A particle-mesh N-body integrator in comoving coordinates.
//!
//! Equations (comoving x in Mpc/h, canonical momentum p = a² dx/dt = a v_pec in km/s, H in
//! km/s per Mpc/h), with the scale factor as the time variable:
//!
//! dx/da = p / (a³ H),   dp/da = −∇ϕ / (a² H),   ∇²ϕ = (3/2) H0² Ω_m δ,
//!
//! where ϕ = a φ is the peculiar potential times a. The leapfrog is kick–drift–kick with the
//! kick and drift factors ∫ da/(a²H) and ∫ da/(a³H) integrated exactly over each step (Quinn
//! et al. 1997), so it stays symplectic for any step spacing. Densities are assigned and forces
//! interpolated with the same cloud-in-cell kernel, and the gradient is taken spectrally with
//! the Nyquist components zeroed, which makes the total momentum exactly conserved (up to
//! rounding): the force operator is antisymmetric.

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use crate::cosmology::Cosmology;
use crate::field::{Fft3, cic_assign, cic_interpolate, cic_window, frequency};
use crate::units::H0_KMS_PER_MPC_H;

/// The PM force solver on an `m³` mesh.
#[derive(Debug)]
pub struct PmSolver {
    mesh: usize,
    box_size: f64,
    omega_m: f64,
    fft: Fft3,
    /// Per mesh mode, −(3/2)H0²Ω_m / (k² W²_CIC(k)): the potential from δ_k, deconvolved
    /// for assignment and interpolation.
    green: Vec<f64>,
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
                let w: f64 = f.iter().map(|&x| cic_window(x, mesh)).product();
                prefactor / (k2 * w * w)
            })
            .collect();
        Self {
            mesh,
            box_size,
            omega_m,
            fft,
            green,
        }
    }

    /// Ω_m the solver was built for.
    pub fn omega_m(&self) -> f64 {
        self.omega_m
    }

    /// The acceleration term −∇ϕ at each particle, in (km/s)² per Mpc/h.
    pub fn accelerations(&self, pos: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let m = self.mesh;
        let cells = (m * m * m) as f64;
        let rho = cic_assign(pos, self.box_size, m);
        let mean = pos.len() as f64 / cells;
        let mut phi: Vec<Complex64> = rho
            .par_iter()
            .map(|&r| Complex64::new(r / mean - 1.0, 0.0))
            .collect();
        drop(rho);
        self.fft.forward(&mut phi);
        phi.par_iter_mut()
            .zip(self.green.par_iter())
            .for_each(|(c, g)| *c *= g);
        let kf = 2.0 * std::f64::consts::PI / self.box_size;
        let mut acc = vec![[0.0; 3]; pos.len()];
        for axis in 0..3 {
            // g_k = −i k ϕ_k.
            let mut g = phi.clone();
            g.par_chunks_mut(m * m).enumerate().for_each(|(i, plane)| {
                for j in 0..m {
                    for k in 0..m {
                        let f = [
                            self.fft.derivative_factor(i),
                            self.fft.derivative_factor(j),
                            self.fft.derivative_factor(k),
                        ];
                        plane[j * m + k] *= Complex64::new(0.0, -kf * f[axis]);
                    }
                }
            });
            self.fft.inverse(&mut g);
            let real: Vec<f64> = g.into_par_iter().map(|c| c.re / cells).collect();
            let at_particles = cic_interpolate(&real, m, self.box_size, pos);
            acc.par_iter_mut()
                .zip(at_particles)
                .for_each(|(a, v)| a[axis] = v);
        }
        acc
    }
}

/// ∫_{a1}^{a2} da / (a² H(a)): the kick factor, in (Mpc/h)/(km/s).
pub fn kick_factor(cosmo: &Cosmology, a1: f64, a2: f64) -> f64 {
    gauss_legendre(|a| 1.0 / (a * a * cosmo.hubble(a)), a1, a2)
}

/// ∫_{a1}^{a2} da / (a³ H(a)): the drift factor, in (Mpc/h)/(km/s).
pub fn drift_factor(cosmo: &Cosmology, a1: f64, a2: f64) -> f64 {
    gauss_legendre(|a| 1.0 / (a * a * a * cosmo.hubble(a)), a1, a2)
}

/// 10-point Gauss–Legendre on four sub-intervals in ln a: the integrands are smooth power laws
/// over one step, so this is exact to rounding for any step the integrator takes.
fn gauss_legendre(f: impl Fn(f64) -> f64, a1: f64, a2: f64) -> f64 {
    const X: [f64; 5] = [
        0.148_874_338_981_631_2,
        0.433_395_394_129_247_2,
        0.679_409_568_299_024_4,
        0.865_063_366_688_984_5,
        0.973_906_528_517_171_7,
    ];
    const W: [f64; 5] = [
        0.295_524_224_714_752_9,
        0.269_266_719_309_996_4,
        0.219_086_362_515_982_0,
        0.149_451_349_150_580_6,
        0.066_671_344_308_688_1,
    ];
    let (l1, l2) = (a1.ln(), a2.ln());
    let parts = 4;
    let width = (l2 - l1) / parts as f64;
    let mut sum = 0.0;
    for p in 0..parts {
        let mid = l1 + (p as f64 + 0.5) * width;
        let half = 0.5 * width;
        for (x, w) in X.iter().zip(W) {
            for s in [-1.0, 1.0] {
                let a = (mid + s * half * x).exp();
                // da = a dln a.
                sum += w * half * f(a) * a;
            }
        }
    }
    sum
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
    acc: Option<Vec<[f64; 3]>>,
}

impl PmState {
    /// A state at scale factor `a` with peculiar velocities `vel` (km/s).
    pub fn new(a: f64, pos: Vec<[f64; 3]>, vel: &[[f64; 3]]) -> Self {
        let mom = vel.iter().map(|v| [a * v[0], a * v[1], a * v[2]]).collect();
        Self {
            a,
            pos,
            mom,
            acc: None,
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
    pub fn step(&mut self, solver: &PmSolver, cosmo: &Cosmology, a_next: f64) {
        let a0 = self.a;
        let a_half = (a0 * a_next).sqrt();
        let acc = self
            .acc
            .take()
            .unwrap_or_else(|| solver.accelerations(&self.pos));
        let k1 = kick_factor(cosmo, a0, a_half);
        kick(&mut self.mom, &acc, k1);
        let d = drift_factor(cosmo, a0, a_next);
        let box_size = solver.box_size;
        self.pos
            .par_iter_mut()
            .zip(self.mom.par_iter())
            .for_each(|(x, p)| {
                for dim in 0..3 {
                    x[dim] = (x[dim] + p[dim] * d).rem_euclid(box_size);
                    // rem_euclid can return box_size itself for tiny negative values.
                    if x[dim] >= box_size {
                        x[dim] -= box_size;
                    }
                }
            });
        let acc = solver.accelerations(&self.pos);
        let k2 = kick_factor(cosmo, a_half, a_next);
        kick(&mut self.mom, &acc, k2);
        self.acc = Some(acc);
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
        let (a1, a2) = (0.02, 0.3);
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
        let solver = PmSolver::new(16, 10.0, 1.0);
        let pos = vec![[4.0, 5.0, 5.0], [6.0, 5.0, 5.0]];
        let acc = solver.accelerations(&pos);
        assert!(acc[0][0] > 0.0 && acc[1][0] < 0.0);
        assert!((acc[0][0] + acc[1][0]).abs() < 1e-9 * acc[0][0].abs());
        assert!(acc[0][1].abs() < 1e-9 * acc[0][0].abs());
    }
}
