//! Top-hat smoothed derivatives for a halo catalogue: the grid evaluation (all points at once)
//! against the exact Fourier sum per point, on a 32³ Gaussian displacement field with haloes of
//! 100 to 3000 particles. The cost of the grid mode is set by the radii and the FFTs, not the
//! points; the hand-run `timing_128` test in `core/tests/science/tophat_grid.rs` times 128³.

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ttt_core::progress::NoProgress;
use ttt_core::torque::tophat::{DisplacementField, TophatEvaluation};

const BOX: f64 = 20.0;

/// Uniform random displacements, smoothed enough by the top-hat for timing purposes.
fn field(n: usize) -> DisplacementField {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let s: Vec<[f64; 3]> = (0..n * n * n)
        .map(|_| [0; 3].map(|_| rng.random_range(-0.1..0.1)))
        .collect();
    DisplacementField::new(&s, n, BOX)
}

/// Haloes with dN/dM ∝ M⁻² from 100 to 3000 particles, at their Lagrangian radii.
fn haloes(n: usize, count: usize) -> Vec<([f64; 3], f64)> {
    let spacing = BOX / n as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    (0..count)
        .map(|_| {
            let m = 100.0 / (1.0 - rng.random::<f64>() * (1.0 - 100.0 / 3000.0));
            let q = [0; 3].map(|_| rng.random::<f64>() * BOX);
            (q, spacing * (3.0 * m / (4.0 * PI)).cbrt())
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let n = 32;
    let f = field(n);
    let mut group = c.benchmark_group("tophat");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(10));
    for (name, evaluation, count) in [
        ("exact", TophatEvaluation::Exact, 50),
        ("grid", TophatEvaluation::Grid, 2000),
    ] {
        let points = haloes(n, count);
        group.throughput(Throughput::Elements(count as u64));
        group.bench_function(BenchmarkId::new(name, n), |b| {
            b.iter(|| {
                f.smoothed_many(black_box(&points), evaluation, &NoProgress)
                    .expect("not cancelled")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
