//! Initial potentials by direct summation and by the Barnes–Hut tree, and whole unbinding runs,
//! on Plummer spheres with 2 % fast interlopers. `cargo bench -p ttt-core --bench unbind`.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ttt_core::halo::tree::{self, PotentialTree};
use ttt_core::halo::unbind::{Epoch, UnbindParams, unbind_group};
use ttt_core::progress::NoProgress;
use ttt_core::units::G;

struct Group {
    pos: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
    mass: Vec<f64>,
}

fn unit_vector(rng: &mut ChaCha8Rng) -> [f64; 3] {
    let z: f64 = rng.random_range(-1.0..1.0);
    let phi = rng.random_range(0.0..std::f64::consts::TAU);
    let s = (1.0 - z * z).sqrt();
    [s * phi.cos(), s * phi.sin(), z]
}

/// A Plummer sphere of `n` particles (1e10 M☉/h each, b = 0.1 Mpc/h, cut at 1 Mpc/h) with
/// velocities at 0.7 of its distribution function's, plus 2 % interlopers at three times the
/// central escape speed.
fn group(n: usize) -> Group {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let (m, b, r_max) = (1e10, 0.1, 1.0);
    let m_tot = m * n as f64;
    let n_fast = n / 50;
    let mut g = Group {
        pos: Vec::with_capacity(n),
        vel: Vec::with_capacity(n),
        mass: vec![m; n],
    };
    while g.pos.len() < n - n_fast {
        let u: f64 = rng.random_range(1e-12..1.0);
        let r = b / (u.powf(-2.0 / 3.0) - 1.0).sqrt();
        if r > r_max {
            continue;
        }
        let q = loop {
            let q: f64 = rng.random();
            if rng.random_range(0.0..0.1) < q * q * (1.0 - q * q).powf(3.5) {
                break q;
            }
        };
        let v_esc = (2.0 * G * m_tot / (r * r + b * b).sqrt()).sqrt();
        g.pos.push(unit_vector(&mut rng).map(|c| r * c));
        g.vel
            .push(unit_vector(&mut rng).map(|c| 0.7 * q * v_esc * c));
    }
    // Three times the escape speed from the centre.
    let v_fast = 3.0 * (2.0 * G * m_tot / b).sqrt();
    while g.pos.len() < n {
        let r = rng.random_range(0.0..0.5);
        g.pos.push(unit_vector(&mut rng).map(|c| r * c));
        g.vel.push(unit_vector(&mut rng).map(|c| v_fast * c));
    }
    g
}

const EPS: f64 = 0.005;

fn potentials(c: &mut Criterion) {
    let mut bench = c.benchmark_group("potentials");
    bench.sample_size(10);
    for n in [10_000, 50_000, 200_000] {
        let g = group(n);
        if n <= 50_000 {
            bench.bench_with_input(BenchmarkId::new("direct", n), &g, |b, g| {
                b.iter(|| tree::direct_potentials(&g.pos, &g.mass, EPS, &NoProgress).unwrap())
            });
        }
        bench.bench_with_input(BenchmarkId::new("tree build", n), &g, |b, g| {
            b.iter(|| PotentialTree::new(&g.pos, &g.mass, EPS).unwrap())
        });
        for theta in [0.5, 0.3] {
            let t = PotentialTree::new(&g.pos, &g.mass, EPS).unwrap();
            bench.bench_with_input(
                BenchmarkId::new(format!("tree θ={theta}"), n),
                &t,
                |b, t| b.iter(|| t.potentials(black_box(theta)).unwrap()),
            );
        }
    }
    bench.finish();
}

fn unbinding(c: &mut Criterion) {
    let mut bench = c.benchmark_group("unbind");
    bench.sample_size(10);
    let epoch = Epoch {
        scale_factor: 1.0,
        hubble: 100.0,
    };
    for n in [10_000, 50_000, 200_000] {
        let g = group(n);
        for (name, direct_max) in [("direct", usize::MAX), ("tree", 0)] {
            if name == "direct" && n > 50_000 {
                continue;
            }
            let params = UnbindParams {
                direct_max,
                ..UnbindParams::new(EPS)
            };
            bench.bench_with_input(BenchmarkId::new(name, n), &g, |b, g| {
                b.iter(|| {
                    unbind_group(&g.pos, &g.vel, &g.mass, epoch, &params, &NoProgress).unwrap()
                })
            });
        }
    }
    bench.finish();
}

criterion_group!(benches, potentials, unbinding);
criterion_main!(benches);
