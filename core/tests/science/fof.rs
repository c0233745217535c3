//! Friends-of-friends: exact agreement with an all-pairs reference on uniform and clustered sets,
//! the boundary of the friendship rule to the last bit, analytic lattice cases, invariance under
//! particle order, periodic translation and thread count, output order, errors, and GADGET-4's
//! own groups on the real fixture.

use std::collections::BTreeSet;
use std::io::BufReader;
use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use ttt_core::halo::fof::{FofError, FofGroups, FofParams, LinkingLength, find_groups};
use ttt_core::periodic::wrap;
use ttt_core::progress::{NoProgress, Progress};
use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{ParticleMass, Snapshot, SnapshotUnits};

use crate::common::FIXTURE;

fn params(l: LinkingLength, min_group: usize) -> FofParams {
    FofParams::new(l, min_group).expect("valid parameters")
}

fn fof(pos: &[[f64; 3]], ids: &[u64], box_size: f64, p: &FofParams) -> FofGroups {
    find_groups(pos, ids, box_size, p, &NoProgress).expect("find_groups")
}

/// The friendship rule as documented: minimum image of the f64 difference of wrapped
/// coordinates, (dx² + dy²) + dz² ≤ ℓ².
fn friends(a: &[f64; 3], b: &[f64; 3], box_size: f64, ell: f64) -> bool {
    let d = |k: usize| {
        let d = wrap(b[k], box_size) - wrap(a[k], box_size);
        if d > box_size / 2.0 {
            d - box_size
        } else if d < -box_size / 2.0 {
            d + box_size
        } else {
            d
        }
    };
    let (dx, dy, dz) = (d(0), d(1), d(2));
    (dx * dx + dy * dy) + dz * dz <= ell * ell
}

fn root(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// All pairs, then components, then the documented output order.
fn brute_force(
    pos: &[[f64; 3]],
    ids: &[u64],
    box_size: f64,
    ell: f64,
    min_group: usize,
) -> FofGroups {
    let n = pos.len();
    let mut parent: Vec<usize> = (0..n).collect();
    for i in 0..n {
        for j in i + 1..n {
            if friends(&pos[i], &pos[j], box_size, ell) {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut groups: Vec<Vec<usize>> = vec![Vec::new(); n];
    for i in 0..n {
        let r = root(&mut parent, i);
        groups[r].push(i);
    }
    let mut groups: Vec<Vec<usize>> = groups
        .into_iter()
        .filter(|g| !g.is_empty() && g.len() >= min_group)
        .map(|mut g| {
            g.sort_by_key(|&m| ids[m]);
            g
        })
        .collect();
    groups.sort_by_key(|g| (std::cmp::Reverse(g.len()), ids[g[0]]));
    let mut offsets = vec![0];
    let mut members = Vec::new();
    for g in groups {
        members.extend(g);
        offsets.push(members.len());
    }
    FofGroups { offsets, members }
}

/// Groups in ID terms, in output order.
fn id_groups(g: &FofGroups, ids: &[u64]) -> Vec<Vec<u64>> {
    (0..g.len())
        .map(|k| g.group(k).iter().map(|&m| ids[m]).collect())
        .collect()
}

fn uniform(n: usize, box_size: f64, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| [0; 3].map(|_| rng.random::<f64>() * box_size))
        .collect()
}

/// Gaussian blobs (the first few centred on faces, an edge and a corner of the box, so they
/// straddle the boundary) plus a uniform background; positions deliberately left unwrapped.
fn clustered(n: usize, box_size: f64, sigma: f64, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut centres = vec![
        [0.0, 0.5, 0.5],
        [0.5, 1.0, 0.3],
        [0.0, 0.0, 0.7],
        [1.0, 1.0, 1.0],
    ];
    for _ in 0..16 {
        centres.push([rng.random(), rng.random(), rng.random()]);
    }
    let normal = Normal::new(0.0, sigma * box_size).expect("sigma > 0");
    (0..n)
        .map(|i| {
            if i % 5 == 0 {
                [0; 3].map(|_| rng.random::<f64>() * box_size)
            } else {
                let c = centres[rng.random_range(0..centres.len())];
                let s = 0.3 + 1.7 * rng.random::<f64>();
                c.map(|x| x * box_size + s * normal.sample(&mut rng))
            }
        })
        .collect()
}

/// Shuffled, sparse IDs, so that ID order and input order differ.
fn shuffled_ids(n: usize, seed: u64) -> Vec<u64> {
    let mut ids: Vec<u64> = (0..n as u64).map(|i| 1000 + 7 * i).collect();
    ids.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    ids
}

fn check_against_brute_force(pos: &[[f64; 3]], box_size: f64, l: LinkingLength, min_group: usize) {
    let ids = shuffled_ids(pos.len(), 99);
    let p = params(l, min_group);
    let ell = p.absolute_length(pos.len(), box_size);
    let got = fof(pos, &ids, box_size, &p);
    let want = brute_force(pos, &ids, box_size, ell, min_group);
    assert_eq!(got, want, "{l:?}, min_group {min_group}");
}

#[test]
fn uniform_sets_match_all_pairs() {
    let pos = uniform(2000, 10.0, 1);
    for b in [0.2, 0.5, 0.9] {
        check_against_brute_force(&pos, 10.0, LinkingLength::Relative(b), 1);
    }
    check_against_brute_force(&pos, 10.0, LinkingLength::Relative(0.7), 3);
}

#[test]
fn clustered_sets_match_all_pairs() {
    let pos = clustered(2000, 100.0, 0.01, 2);
    let groups = fof(
        &pos,
        &shuffled_ids(2000, 99),
        100.0,
        &params(LinkingLength::Relative(0.2), 20),
    );
    assert!(
        groups.len() >= 10,
        "the blobs form groups: {}",
        groups.len()
    );
    for b in [0.05, 0.2, 0.4] {
        for min_group in [1, 5] {
            check_against_brute_force(&pos, 100.0, LinkingLength::Relative(b), min_group);
        }
    }
}

#[test]
fn tiny_linking_length_matches_all_pairs() {
    // ℓ far below the spacing takes the path where cells are wider than ℓ and every candidate
    // pair is tested; tight blobs still give groups.
    let pos = clustered(2000, 1.0, 2e-4, 3);
    for ell in [1e-4, 4e-4] {
        check_against_brute_force(&pos, 1.0, LinkingLength::Absolute(ell), 1);
    }
    let g = fof(
        &pos,
        &shuffled_ids(2000, 99),
        1.0,
        &params(LinkingLength::Absolute(4e-4), 10),
    );
    assert!(!g.is_empty());
}

#[test]
fn linking_lengths_near_half_the_box_match_all_pairs() {
    // Few cells per side: stencils wrap onto themselves.
    let pos = uniform(300, 1.0, 4);
    for ell in [0.05, 0.12, 0.3, 0.4999] {
        check_against_brute_force(&pos, 1.0, LinkingLength::Absolute(ell), 1);
    }
    let pos = clustered(300, 1.0, 0.05, 5);
    check_against_brute_force(&pos, 1.0, LinkingLength::Absolute(0.2), 1);
}

/// Whether two particles at `a` and `b`, alone in a box, are one group.
fn linked(a: [f64; 3], b: [f64; 3], box_size: f64, l: LinkingLength) -> bool {
    let g = find_groups(&[a, b], &[1, 2], box_size, &params(l, 2), &NoProgress).expect("valid");
    g.len() == 1
}

#[test]
fn pairs_exactly_at_the_linking_length() {
    let ell = 0.25;
    let abs = LinkingLength::Absolute(ell);
    let up = f64::next_up;
    let down = f64::next_down;
    for axis in 0..3 {
        let at = |x0: f64, x1: f64| {
            let (mut a, mut b) = ([1.5; 3], [1.5; 3]);
            a[axis] = x0;
            b[axis] = x1;
            (a, b)
        };
        // Inside the box: 1.0 to 1.25 is exactly ℓ.
        for (x1, friends) in [(1.25, true), (up(1.25), false), (down(1.25), true)] {
            let (a, b) = at(1.0, x1);
            assert_eq!(linked(a, b, 4.0, abs), friends, "axis {axis}, {x1}");
            assert_eq!(linked(b, a, 4.0, abs), friends, "axis {axis}, swapped");
        }
        // Across the boundary: 0.125 to 3.875 is 0.25 through the wrap.
        for (x1, friends) in [(3.875, true), (down(3.875), false), (up(3.875), true)] {
            let (a, b) = at(0.125, x1);
            assert_eq!(linked(a, b, 4.0, abs), friends, "axis {axis}, wrap {x1}");
        }
        // The same through an unwrapped copy of the second particle.
        let (a, b) = at(0.125, 3.875 - 4.0);
        assert!(linked(a, b, 4.0, abs));
        let (a, b) = at(0.125, down(3.875) - 4.0);
        assert!(!linked(a, b, 4.0, abs));
    }
    // ℓ = ℓ ± 1 ulp for a linking length that is not a round number.
    let odd = 0.123_456_789;
    for (sep, friends) in [(odd, true), (up(odd), false), (down(odd), true)] {
        assert_eq!(
            linked([0.0; 3], [sep, 0.0, 0.0], 1.0, LinkingLength::Absolute(odd)),
            friends
        );
    }
    // Relative: ℓ from absolute_length for two particles; the pair at ℓ and one ulp beyond.
    let rel = LinkingLength::Relative(0.3);
    let l = params(rel, 1).absolute_length(2, 3.0);
    for (sep, friends) in [(l, true), (up(l), false)] {
        assert_eq!(linked([0.0; 3], [0.0, sep, 0.0], 3.0, rel), friends);
        // Across the boundary (−sep wraps to L − sep, rounded): whatever the rule says.
        let b = [0.0, 0.0, -sep];
        assert_eq!(
            linked([0.0; 3], b, 3.0, rel),
            friends_direct([0.0; 3], b, 3.0, l)
        );
    }
    // A diagonal pair (1, 2, 2)/8 at exactly ℓ = 3/8, and ℓ one ulp shorter.
    let (a, b) = ([0.5; 3], [0.625, 0.75, 0.75]);
    for (l, friends) in [(0.375, true), (up(0.375), true), (down(0.375), false)] {
        assert_eq!(
            linked(a, b, 1.0, LinkingLength::Absolute(l)),
            friends,
            "{l}"
        );
        assert_eq!(
            linked(b, a, 1.0, LinkingLength::Absolute(l)),
            friends,
            "{l}"
        );
    }
}

fn friends_direct(a: [f64; 3], b: [f64; 3], box_size: f64, ell: f64) -> bool {
    friends(&a, &b, box_size, ell)
}

#[test]
fn uniform_lattice_gives_singletons_or_one_group() {
    // 16³ lattice of spacing 1 in a box of 16: distances are exact.
    let side = 16;
    let pos: Vec<[f64; 3]> = (0..side * side * side)
        .map(|i| [i / (side * side), (i / side) % side, i % side].map(|k| k as f64))
        .collect();
    let ids = shuffled_ids(pos.len(), 7);
    let n = pos.len();
    let singles = fof(&pos, &ids, 16.0, &params(LinkingLength::Relative(0.999), 1));
    assert_eq!(singles.len(), n);
    assert_eq!(singles.offsets, (0..=n).collect::<Vec<_>>());
    let in_id_order: Vec<u64> = singles.members.iter().map(|&m| ids[m]).collect();
    assert!(in_id_order.windows(2).all(|w| w[0] < w[1]));
    assert!(fof(&pos, &ids, 16.0, &params(LinkingLength::Relative(0.999), 2)).is_empty());
    for b in [1.0, 1.5] {
        let one = fof(&pos, &ids, 16.0, &params(LinkingLength::Relative(b), 2));
        assert_eq!(one.len(), 1, "b = {b}");
        assert_eq!(one.group(0).len(), n);
    }
    // Shifted by half a cell and across the boundary: still one group at b = 1.
    let shifted: Vec<[f64; 3]> = pos.iter().map(|p| p.map(|x| x - 7.5)).collect();
    let one = fof(
        &shifted,
        &ids,
        16.0,
        &params(LinkingLength::Absolute(1.0), 1),
    );
    assert_eq!(one.len(), 1);
}

#[test]
fn sizes_descending_ties_by_smallest_id_and_min_group() {
    // Chains along x (spacing 0.5, ℓ = 0.6) of 3, 5, 3, 1 and 2 particles placed far apart; IDs
    // chosen so the two chains of three tie and the second has the smaller minimum ID.
    let chains: [([f64; 3], &[u64]); 5] = [
        ([1.0, 1.0, 1.0], &[50, 40, 60]),
        ([1.0, 5.0, 1.0], &[9, 8, 7, 100, 6]),
        ([1.0, 1.0, 5.0], &[30, 45, 70]),
        ([5.0, 5.0, 5.0], &[1]),
        ([9.9, 9.0, 9.0], &[200, 2]),
    ];
    let mut pos = Vec::new();
    let mut ids = Vec::new();
    for (start, chain_ids) in chains {
        for (k, &id) in chain_ids.iter().enumerate() {
            pos.push([start[0] + 0.5 * k as f64, start[1], start[2]]);
            ids.push(id);
        }
    }
    let p = |m| params(LinkingLength::Absolute(0.6), m);
    let g = fof(&pos, &ids, 12.0, &p(1));
    assert_eq!(
        id_groups(&g, &ids),
        vec![
            vec![6, 7, 8, 9, 100],
            vec![30, 45, 70],
            vec![40, 50, 60],
            vec![2, 200],
            vec![1],
        ]
    );
    assert_eq!(g.offsets, vec![0, 5, 8, 11, 13, 14]);
    let g3 = fof(&pos, &ids, 12.0, &p(3));
    assert_eq!(id_groups(&g3, &ids), id_groups(&g, &ids)[..3].to_vec());
    assert!(fof(&pos, &ids, 12.0, &p(6)).is_empty());
    // The pair of IDs 2 and 200 moved to straddle the boundary x = 0 (0.4 apart through it).
    let mut wrapped = pos.clone();
    let last = wrapped.len() - 1;
    wrapped[last - 1][0] = 11.8;
    wrapped[last][0] = 0.2 - 12.0;
    let g = fof(&wrapped, &ids, 12.0, &p(2));
    assert_eq!(id_groups(&g, &ids)[3], vec![2, 200]);
}

fn invalid_field(r: Result<FofGroups, FofError>) -> &'static str {
    match r {
        Err(FofError::Invalid { field, .. }) => field,
        other => panic!("expected an Invalid error, got {other:?}"),
    }
}

#[test]
fn bad_input_is_an_error() {
    let ok = params(LinkingLength::Relative(0.2), 1);
    let pos = [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]];
    let run = |pos: &[[f64; 3]], ids: &[u64], box_size: f64, p: &FofParams| {
        find_groups(pos, ids, box_size, p, &NoProgress)
    };
    assert_eq!(invalid_field(run(&pos, &[1], 1.0, &ok)), "ids");
    assert_eq!(invalid_field(run(&pos, &[3, 3], 1.0, &ok)), "ids");
    // Sparse IDs take the sorting path of the duplicate check.
    assert_eq!(
        invalid_field(run(&pos, &[u64::MAX, u64::MAX], 1.0, &ok)),
        "ids"
    );
    let many = uniform(100, 1.0, 8);
    let mut ids: Vec<u64> = (0..100).map(|i| i * (u64::MAX / 128)).collect();
    ids[70] = ids[3];
    match run(&many, &ids, 1.0, &ok) {
        Err(FofError::Invalid { field, detail }) => {
            assert_eq!(field, "ids");
            assert!(detail.contains(&ids[3].to_string()), "{detail}");
        }
        other => panic!("{other:?}"),
    }
    ids[70] = 12345;
    assert!(run(&many, &ids, 1.0, &ok).is_ok());
    for b in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert_eq!(invalid_field(run(&pos, &[1, 2], b, &ok)), "box_size");
    }
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut p = pos;
        p[1][2] = bad;
        assert_eq!(invalid_field(run(&p, &[1, 2], 1.0, &ok)), "pos");
    }
    // ℓ ≥ L/2: absolute, and relative with too few particles (b · L / 2^(1/3) ≥ L/2).
    let half = params(LinkingLength::Absolute(0.5), 1);
    assert_eq!(
        invalid_field(run(&pos, &[1, 2], 1.0, &half)),
        "linking_length"
    );
    let wide = params(LinkingLength::Relative(0.7), 1);
    assert_eq!(
        invalid_field(run(&pos, &[1, 2], 1.0, &wide)),
        "linking_length"
    );
    assert!(
        run(
            &pos,
            &[1, 2],
            1.0,
            &params(LinkingLength::Absolute(0.4999), 1)
        )
        .is_ok()
    );
    for l in [0.0, -0.1, f64::NAN, f64::INFINITY] {
        for ll in [LinkingLength::Relative(l), LinkingLength::Absolute(l)] {
            let e = FofParams::new(ll, 1).expect_err("bad linking length");
            assert!(matches!(
                e,
                FofError::Invalid {
                    field: "linking_length",
                    ..
                }
            ));
        }
    }
    let e = FofParams::new(LinkingLength::Relative(0.2), 0).expect_err("min_group 0");
    assert!(matches!(
        e,
        FofError::Invalid {
            field: "min_group",
            ..
        }
    ));
    // No particles: no groups.
    let empty = run(&[], &[], 1.0, &ok).expect("empty input");
    assert!(empty.is_empty());
    assert_eq!(empty.offsets, vec![0]);
}

#[test]
fn params_accessors_and_linking_length() {
    let p = params(LinkingLength::Relative(0.2), 20);
    assert_eq!(p.linking_length(), LinkingLength::Relative(0.2));
    assert_eq!(p.min_group(), 20);
    // Perfect cubes use the exact integer side.
    assert_eq!(
        p.absolute_length(32 * 32 * 32, 10.56875),
        0.2 * (10.56875 / 32.0)
    );
    assert_eq!(
        p.absolute_length(256 * 256 * 256, 100.0),
        0.2 * (100.0 / 256.0)
    );
    let a = params(LinkingLength::Absolute(0.07), 1);
    assert_eq!(a.absolute_length(12345, 100.0), 0.07);
    let json = serde_json::to_string(&LinkingLength::Relative(0.2)).expect("json");
    assert_eq!(json, r#"{"relative":0.2}"#);
}

struct CancelAfter {
    checks: AtomicUsize,
    limit: usize,
    reports: AtomicUsize,
}

impl Progress for CancelAfter {
    fn report(&self, stage: &str, fraction: f64) {
        assert_eq!(stage, "fof");
        assert!((0.0..=1.0).contains(&fraction));
        self.reports.fetch_add(1, Ordering::Relaxed);
    }
    fn is_cancelled(&self) -> bool {
        self.checks.fetch_add(1, Ordering::Relaxed) >= self.limit
    }
}

#[test]
fn progress_and_cancellation() {
    let pos = clustered(3000, 10.0, 0.01, 9);
    let ids: Vec<u64> = (0..3000).collect();
    let p = params(LinkingLength::Relative(0.2), 1);
    for limit in [0, 1, 5] {
        let c = CancelAfter {
            checks: AtomicUsize::new(0),
            limit,
            reports: AtomicUsize::new(0),
        };
        let r = find_groups(&pos, &ids, 10.0, &p, &c);
        assert!(matches!(r, Err(FofError::Cancelled(_))), "limit {limit}");
    }
    let c = CancelAfter {
        checks: AtomicUsize::new(0),
        limit: usize::MAX,
        reports: AtomicUsize::new(0),
    };
    assert!(find_groups(&pos, &ids, 10.0, &p, &c).is_ok());
    assert!(c.reports.load(Ordering::Relaxed) >= 3);
    assert!(c.checks.load(Ordering::Relaxed) >= 3);
}

/// Points on a grid of multiples of 2^-20 in the unit box: clustered blobs (with widths drawn
/// from the seed) plus background, so that translations by multiples of 2^-20 are exact.
fn dyadic_set(n: usize, seed: u64) -> Vec<[f64; 3]> {
    const GRID: f64 = (1u64 << 20) as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sigma = 0.002 + 0.02 * rng.random::<f64>();
    clustered(n, 1.0, sigma, seed ^ 0x5eed)
        .into_iter()
        .map(|p| p.map(|x| (wrap(x, 1.0) * GRID).floor().rem_euclid(GRID) / GRID))
        .collect()
}

fn run_in_pool(threads: usize, f: impl FnOnce() -> FofGroups + Send) -> FofGroups {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(f)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn invariant_under_order_translation_and_threads(
        seed in any::<u64>(),
        n in 200usize..800,
        b in 0.1f64..0.6,
        shift in prop::array::uniform3(-(1i64 << 21)..(1i64 << 21)),
        min_group in 1usize..4,
    ) {
        let pos = dyadic_set(n, seed);
        let ids = shuffled_ids(n, seed);
        let p = params(LinkingLength::Relative(b), min_group);
        let base = run_in_pool(1, || fof(&pos, &ids, 1.0, &p));
        let reference = id_groups(&base, &ids);
        prop_assert_eq!(&base, &brute_force(&pos, &ids, 1.0, p.absolute_length(n, 1.0), min_group));

        let two = run_in_pool(2, || fof(&pos, &ids, 1.0, &p));
        prop_assert_eq!(&two, &base);

        // Same (ID, position) pairs in another order.
        let mut perm: Vec<usize> = (0..n).collect();
        perm.shuffle(&mut ChaCha8Rng::seed_from_u64(seed.wrapping_add(1)));
        let pos_p: Vec<[f64; 3]> = perm.iter().map(|&i| pos[i]).collect();
        let ids_p: Vec<u64> = perm.iter().map(|&i| ids[i]).collect();
        let permuted = run_in_pool(2, || fof(&pos_p, &ids_p, 1.0, &p));
        prop_assert_eq!(&id_groups(&permuted, &ids_p), &reference);

        // Rigid translation by multiples of 2^-20 (up to ±2 boxes): exact, so identical groups.
        let t = shift.map(|s| s as f64 / (1u64 << 20) as f64);
        let moved: Vec<[f64; 3]> = pos.iter().map(|x| [x[0] + t[0], x[1] + t[1], x[2] + t[2]]).collect();
        let translated = run_in_pool(2, || fof(&moved, &ids, 1.0, &p));
        prop_assert_eq!(&translated, &base);
    }
}

fn read_snapshot(rel: &str) -> Snapshot {
    let path = format!("{FIXTURE}{rel}");
    let file = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let (g, _) = gadget::read_file(&mut BufReader::new(file)).expect("readable snapshot");
    Snapshot::from_gadget(g, &SnapshotUnits::default(), 1).expect("dark matter")
}

#[test]
fn gadget4_fixture_groups_match_gadget4() {
    let snap = read_snapshot("format1/snapshot_005");
    assert_eq!(snap.pos.len(), 32 * 32 * 32);
    let lengths: Vec<usize> = std::fs::read_to_string(format!("{FIXTURE}fof_grouplen_z0.txt"))
        .expect("group lengths")
        .split_whitespace()
        .map(|s| s.parse().expect("a length"))
        .collect();
    let p = params(LinkingLength::Relative(0.2), 20);
    let groups = fof(&snap.pos, &snap.ids, snap.box_mpc_h, &p);
    let ours: Vec<usize> = (0..groups.len()).map(|g| groups.group(g).len()).collect();
    assert_eq!(ours, lengths);

    // Membership: GADGET-4 writes the particles in group order, so its group k is the k-th run
    // of the file. Ties in length may be ordered differently, so compare as sets.
    let mut at = 0;
    let theirs: BTreeSet<Vec<u64>> = lengths
        .iter()
        .map(|&len| {
            let mut g = snap.ids[at..at + len].to_vec();
            at += len;
            g.sort_unstable();
            g
        })
        .collect();
    let ours: BTreeSet<Vec<u64>> = id_groups(&groups, &snap.ids).into_iter().collect();
    assert_eq!(ours, theirs);

    // GADGET-4's own linking length is b (m/ρ̄)^(1/3) with ρ̄ = Ω_m 3H²/(8πG) in its internal
    // units (kpc/h, 1e10 M☉/h, km/s) and its cgs constants G = 6.6738e-8, H = 3.2407789e-18 h/s:
    // 1.03e-8 shorter than 0.2 L/32 for this run. No pair separation lies in between (the
    // nearest is 1.8e-6 ℓ away), so it gives the same groups.
    let (g_cgs, h_cgs, unit_len, unit_mass, unit_vel) =
        (6.6738e-8, 3.2407789e-18, 3.085678e21, 1.989e43, 1e5);
    let unit_time: f64 = unit_len / unit_vel;
    let g_int = g_cgs / unit_len.powi(3) * unit_mass * unit_time * unit_time;
    let h_int = h_cgs * unit_time;
    let rho_mean = snap.omega_m * 3.0 * h_int * h_int / (8.0 * std::f64::consts::PI * g_int);
    let ParticleMass::Uniform(m) = snap.mass else {
        panic!("the fixture has one mass")
    };
    let ell_gadget = 0.2 * (m / 1e10 / rho_mean).cbrt() * 1e-3;
    let ell_ours = p.absolute_length(snap.pos.len(), snap.box_mpc_h);
    let rel = ell_gadget / ell_ours - 1.0;
    assert!((-1.1e-8..-0.9e-8).contains(&rel), "{rel:e}");
    let theirs_ell = fof(
        &snap.pos,
        &snap.ids,
        snap.box_mpc_h,
        &params(LinkingLength::Absolute(ell_gadget), 20),
    );
    assert_eq!(theirs_ell, groups);

    // The independent reference's halo sizes (groups above 100 particles) agree too.
    let csv = std::fs::read_to_string(format!("{FIXTURE}reference/fof-only/haloes.csv"))
        .expect("reference haloes");
    let reference: Vec<usize> = csv
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .nth(1)
                .expect("n_fof")
                .parse()
                .expect("a count")
        })
        .collect();
    assert!(!reference.is_empty());
    let big: Vec<usize> = lengths.iter().copied().filter(|&l| l > 100).collect();
    assert_eq!(reference, big);
}
