//! The demo universe against physics: the input spectrum, linear growth, an unperturbed
//! lattice, momentum conservation and reproducibility.

use ttt_core::field::particle_power_spectrum;
use ttt_core::synth::pm::{PmSolver, PmState, step_schedule};
use ttt_core::synth::{self, SynthError, SynthOutput, SynthParams};

fn small_params(grid: usize) -> SynthParams {
    // The paper's particle mass: 0.33027 Mpc/h spacing.
    SynthParams::tau_cdm(grid, 21.1375 * grid as f64 / 64.0)
}

fn periodic_delta(dx: f64, l: f64) -> f64 {
    dx - l * (dx / l).round()
}

fn run_collect(params: &SynthParams) -> Vec<SynthOutput> {
    let mut outs = Vec::new();
    synth::run::<SynthError>(
        params,
        |o| {
            outs.push(o);
            Ok(())
        },
        |_, _| {},
    )
    .expect("run succeeds");
    outs
}

#[test]
fn initial_power_spectrum_matches_input_within_cosmic_variance() {
    let mut params = SynthParams::tau_cdm(64, 100.0);
    params.outputs_z = vec![50.0];
    let outs = run_collect(&params);
    let ic = &outs[0];
    let d2 = params.cosmology.growth(ic.scale_factor).powi(2);
    // Measured on a mesh twice as fine as the lattice, below half the particle Nyquist
    // frequency, where neither CIC aliasing nor the lattice's discreteness matters.
    let bins = particle_power_spectrum(&ic.pos, params.box_mpc_h, 128);
    let mut chi2 = 0.0;
    let mut dof = 0;
    for b in bins
        .iter()
        .filter(|b| b.k < 0.5 * std::f64::consts::PI * 64.0 / params.box_mpc_h)
    {
        let expect = params.spectrum.power(b.k) * d2;
        // One mode's |δ|² is exponential: the bin mean has relative variance 1/modes.
        let sigma = expect / (b.modes as f64).sqrt();
        let pull = (b.power - expect) / sigma;
        assert!(
            pull.abs() < 5.0,
            "k = {}: P = {} vs {} ({} modes)",
            b.k,
            b.power,
            expect,
            b.modes
        );
        chi2 += pull * pull;
        dof += 1;
    }
    assert!(dof >= 10);
    assert!(
        chi2 / (dof as f64) < 2.0,
        "chi2/dof = {}",
        chi2 / dof as f64
    );
}

#[test]
fn large_scale_power_grows_as_growth_factor_squared() {
    // A 50 Mpc/h box keeps its largest modes linear at z = 3.
    let mut params = SynthParams::tau_cdm(32, 50.0);
    params.outputs_z = vec![50.0, 3.0];
    let outs = run_collect(&params);
    let p0 = particle_power_spectrum(&outs[0].pos, params.box_mpc_h, 64);
    let p1 = particle_power_spectrum(&outs[1].pos, params.box_mpc_h, 64);
    let c = &params.cosmology;
    let expect = (c.growth(outs[1].scale_factor) / c.growth(outs[0].scale_factor)).powi(2);
    // The three largest-scale bins: same modes in both, so cosmic variance cancels.
    for (b0, b1) in p0.iter().zip(&p1).take(3) {
        let ratio = b1.power / b0.power / expect;
        assert!(
            (ratio - 1.0).abs() < 0.04,
            "k = {}: growth ratio off by {}",
            b0.k,
            ratio - 1.0
        );
    }
}

#[test]
fn unperturbed_lattice_stays_at_rest() {
    let params = small_params(16);
    let n = params.grid;
    let pos: Vec<[f64; 3]> = (0..n * n * n)
        .map(|i| synth::ic::lattice_site(i, n, params.box_mpc_h))
        .collect();
    let vel = vec![[0.0; 3]; pos.len()];
    let mut solver = PmSolver::new(2 * n, params.box_mpc_h, 1.0);
    let mut state = PmState::new(1.0 / 51.0, pos.clone(), &vel);
    for a in step_schedule(1.0 / 51.0, &[1.0], 0.1) {
        state.step(&mut solver, &params.cosmology, a);
    }
    let spacing = params.box_mpc_h / n as f64;
    let l = params.box_mpc_h;
    let max_shift = state
        .pos
        .iter()
        .zip(&pos)
        .flat_map(|(x, q)| (0..3).map(move |d| periodic_delta(x[d] - q[d], l).abs()))
        .fold(0.0, f64::max);
    assert!(max_shift < 1e-9 * spacing, "lattice moved by {max_shift}");
}

#[test]
fn total_momentum_stays_zero_and_runs_are_reproducible_across_thread_counts() {
    let mut params = small_params(16);
    params.outputs_z = vec![50.0, 1.2, 0.0];
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let a = one.install(|| run_collect(&params));
    let b = two.install(|| run_collect(&params));
    assert_eq!(a.len(), 3);
    for (x, y) in a.iter().zip(&b) {
        let bits = |o: &SynthOutput| -> Vec<u64> {
            o.pos
                .iter()
                .chain(&o.vel)
                .flat_map(|v| v.map(f64::to_bits))
                .collect()
        };
        assert!(
            bits(x) == bits(y),
            "output {} differs between 1 and 2 threads",
            x.index
        );
        let sum: [f64; 3] = x
            .vel
            .iter()
            .fold([0.0; 3], |s, v| [s[0] + v[0], s[1] + v[1], s[2] + v[2]]);
        let scale: f64 = x
            .vel
            .iter()
            .map(|v| v.iter().map(|c| c.abs()).sum::<f64>())
            .sum();
        for s in sum {
            assert!(
                s.abs() < 1e-10 * scale,
                "net momentum {s} against {scale} at z = {}",
                x.redshift
            );
        }
    }
    // Structure formed: late velocities are much larger than early ones.
    let rms = |o: &SynthOutput| {
        (o.vel.iter().map(|v| v[0] * v[0]).sum::<f64>() / o.vel.len() as f64).sqrt()
    };
    assert!(rms(&a[2]) > 3.0 * rms(&a[0]));
}

#[test]
fn initial_velocities_are_the_growing_mode() {
    // v = a H f D S and x − q = D S, so v = a H f (x − q) particle by particle.
    let mut params = small_params(16);
    params.outputs_z = vec![50.0];
    let outs = run_collect(&params);
    let a = outs[0].scale_factor;
    let c = &params.cosmology;
    let factor = a * c.hubble(a) * c.growth_rate(a);
    let l = params.box_mpc_h;
    for (i, (x, v)) in outs[0].pos.iter().zip(&outs[0].vel).enumerate() {
        let q = synth::ic::lattice_site(i, params.grid, l);
        for d in 0..3 {
            let dx = periodic_delta(x[d] - q[d], l);
            assert!((v[d] - factor * dx).abs() < 1e-9 * (1.0 + v[d].abs()));
        }
    }
}

#[test]
fn invalid_parameters_name_the_field() {
    let mut p = small_params(16);
    p.outputs_z = vec![60.0];
    let err = p.validate().unwrap_err();
    assert!(err.to_string().contains("outputs_z"), "{err}");
    let mut p = small_params(16);
    p.box_mpc_h = -1.0;
    assert!(p.validate().unwrap_err().to_string().contains("box_mpc_h"));
}

#[test]
fn axial_plane_wave_grows_as_the_linear_growth_factor() {
    // A displacement along x that depends on x alone moves whole lattice planes: the sheet
    // model, whose exact evolution before shell crossing is the Zel'dovich one, x = q + D S.
    let (n, l) = (32, 100.0);
    let params = SynthParams::tau_cdm(n, l);
    let c = &params.cosmology;
    let (a0, a1) = (1.0 / 51.0, 0.25);
    let mut solver = PmSolver::new(2 * n, l, 1.0);
    for (mode, tol) in [(1, 0.002), (2, 0.003), (4, 0.012)] {
        let k = 2.0 * std::f64::consts::PI * mode as f64 / l;
        let amp = 0.01 * l / mode as f64;
        let d0 = c.growth(a0);
        let vfac = a0 * c.hubble(a0) * c.growth_rate(a0) * d0;
        let sites: Vec<[f64; 3]> = (0..n * n * n)
            .map(|i| synth::ic::lattice_site(i, n, l))
            .collect();
        let pos: Vec<[f64; 3]> = sites
            .iter()
            .map(|q| {
                [
                    (q[0] + d0 * amp * (k * q[0]).sin()).rem_euclid(l),
                    q[1],
                    q[2],
                ]
            })
            .collect();
        let vel: Vec<[f64; 3]> = sites
            .iter()
            .map(|q| [vfac * amp * (k * q[0]).sin(), 0.0, 0.0])
            .collect();
        let mut state = PmState::new(a0, pos, &vel);
        for a in step_schedule(a0, &[a1], 0.03) {
            state.step(&mut solver, c, a);
        }
        // Least-squares amplitude of the displacement's sine component.
        let (mut num, mut den) = (0.0, 0.0);
        for (x, q) in state.pos.iter().zip(&sites) {
            let s = (k * q[0]).sin();
            num += periodic_delta(x[0] - q[0], l) * s;
            den += s * s * amp;
        }
        let growth = num / den / c.growth(a1);
        assert!(
            (growth - 1.0).abs() < tol,
            "mode {mode}: grew {growth} times the linear D"
        );
    }
}
