//! Spin–spin correlations of 10⁵ haloes at random positions with isotropic spins in a
//! 150 Mpc/h box, 10 bins from 0.3 to 20 Mpc/h (about 5·10⁷ pairs): jackknife errors over 4³
//! sub-volumes and bootstrap errors from 100 resamples. `cargo bench -p ttt-core --bench
//! correlation`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use ttt_core::correlation::{Bins, ErrorEstimate, spin_correlation};

const BOX: f64 = 150.0;

fn haloes(n: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let pos = (0..n)
        .map(|_| [0; 3].map(|_| rng.random::<f64>() * BOX))
        .collect();
    let spins = (0..n)
        .map(|_| [0; 3].map(|_| StandardNormal.sample(&mut rng)))
        .collect();
    (pos, spins)
}

fn bench(c: &mut Criterion) {
    let (pos, spins) = haloes(100_000);
    let bins = Bins::log(0.3, 20.0, 10).unwrap();
    let mut group = c.benchmark_group("spin_correlation 1e5 haloes");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(30));
    for (name, errors) in [
        ("jackknife side 4", ErrorEstimate::Jackknife { side: 4 }),
        (
            "bootstrap 100",
            ErrorEstimate::Bootstrap {
                samples: 100,
                seed: 2,
            },
        ),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| spin_correlation(black_box(&pos), &spins, BOX, &bins, &errors))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
