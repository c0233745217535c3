//! Friends-of-friends on a synthetic clustered set: half the particles in NFW haloes
//! (concentration 10, mean density 200 ρ̄ inside the virial radius, abundance dN/dM ∝ M⁻² from
//! 20 to N/100 particles), half uniform, in shuffled order; b = 0.2, groups of 20 or more.
//! 64³ and 128³ particles, on the default thread pool and on one thread.

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ttt_core::halo::fof::{FofParams, LinkingLength, find_groups};
use ttt_core::progress::NoProgress;

const BOX: f64 = 100.0;

/// Mass inside radius x·r_s of an NFW halo, in units of 4π ρ_s r_s³.
fn nfw_mass(x: f64) -> f64 {
    (1.0 + x).ln() - x / (1.0 + x)
}

fn clustered(side: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<u64>) {
    let n = side * side * side;
    let spacing = BOX / side as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pos = Vec::with_capacity(n);
    let (m_min, m_max, c) = (20.0, (n as f64 / 100.0).max(40.0), 10.0);
    while pos.len() < n / 2 {
        let u: f64 = rng.random();
        let m = ((m_min / (1.0 - u * (1.0 - m_min / m_max))) as usize).min(n / 2 - pos.len());
        let r_vir = spacing * (3.0 * m as f64 / (800.0 * PI)).cbrt();
        let centre = [0; 3].map(|_| rng.random::<f64>() * BOX);
        for _ in 0..m.max(1) {
            // Invert the enclosed mass by bisection for the radius.
            let target = rng.random::<f64>() * nfw_mass(c);
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if nfw_mass(c * mid) < target {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let r = r_vir * 0.5 * (lo + hi);
            let cos_t: f64 = 2.0 * rng.random::<f64>() - 1.0;
            let phi = 2.0 * PI * rng.random::<f64>();
            let sin_t = (1.0 - cos_t * cos_t).sqrt();
            let dir = [sin_t * phi.cos(), sin_t * phi.sin(), cos_t];
            pos.push([0, 1, 2].map(|k| (centre[k] + r * dir[k]).rem_euclid(BOX)));
        }
    }
    while pos.len() < n {
        pos.push([0; 3].map(|_| rng.random::<f64>() * BOX));
    }
    pos.shuffle(&mut rng);
    (pos, (1..=n as u64).collect())
}

fn bench(c: &mut Criterion) {
    let params = FofParams::new(LinkingLength::Relative(0.2), 20).expect("valid parameters");
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let mut group = c.benchmark_group("fof_clustered");
    group.sample_size(10).warm_up_time(Duration::from_secs(1));
    for side in [64usize, 128] {
        let (pos, ids) = clustered(side, 42);
        group.throughput(Throughput::Elements(pos.len() as u64));
        group.measurement_time(Duration::from_secs(if side > 64 { 12 } else { 6 }));
        let run = || find_groups(black_box(&pos), &ids, BOX, &params, &NoProgress).expect("fof");
        let threads = rayon::current_num_threads();
        group.bench_function(BenchmarkId::new(format!("{threads}_threads"), side), |b| {
            b.iter(run)
        });
        group.bench_function(BenchmarkId::new("1_thread", side), |b| {
            b.iter(|| one_thread.install(run))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
