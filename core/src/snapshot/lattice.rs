//! Whether particle IDs follow an N-GenIC-style lattice, and which convention maps an ID to its
//! unperturbed (Lagrangian) grid position.
//!
//! N = n³ particles with contiguous IDs from `id_offset` sit, before displacement, on the grid
//! site k = ID − id_offset, decoded with either x or z as the slowest index, at
//! q = (i + s)·L/n with s = 0 or ½. The convention is chosen as the one for which the
//! minimum-image displacements x − q are smallest in the rms.
//!
//! # Initial conditions or an evolved state
//! What makes initial conditions is that no orbits have crossed yet: the map q → x is still
//! one-to-one and smooth, so neighbouring lattice particles keep their order. A snapshot is
//! taken for initial conditions when fewer than [`IC_MAX_CROSSED_FRACTION`] of the pairs of
//! lattice neighbours (q, q + h e_a) have swapped order along their axis a. This does not depend
//! on the box or the resolution, which the rms displacement does: Zel'dovich and 2LPT ICs sit
//! at 0.1–0.5 spacings rms (0.10 for the 32³ GADGET-4 fixture at z = 50, 0.27 for 256³ in
//! 84.55 Mpc/h) and more for finer lattices in the same box, with 1–2 % of particles beyond half
//! a spacing, while the fixture's z = 3 is 1.2 spacings rms. Linear ICs have no crossed pair
//! (a strain ∂S_a/∂q_a below −1 is a many-sigma event while the grid-scale density contrast is
//! well below 1), and the fixture's z = 3 already has 0.46 % of its pairs crossed, 46 times the
//! threshold, on the coarsest lattice of any test (32³; a finer one is more non-linear at its
//! spacing). A snapshot the user names as the ICs is trusted whatever it looks like: only
//! displacements too large for x − q to be unwrapped across the periodic box
//! ([`MAX_UNWRAPPABLE_DISPLACEMENT`]) are refused, since no q can then be right.

/// Fraction of crossed pairs of lattice neighbours below which a displaced lattice is taken for
/// initial conditions rather than an evolved state.
pub const IC_MAX_CROSSED_FRACTION: f64 = 1e-4;

/// RMS displacement from the lattice, in spacings, above which a trusted IC snapshot is
/// reported as having unusually large displacements.
pub const IC_MAX_RMS_DISPLACEMENT: f64 = 1.0;

/// Largest displacement |x − q|, as a fraction of the box side, for which the minimum image
/// unwraps x − q without ambiguity: a particle that moved further could have come from the
/// other side, and its q (or the IDs' convention) cannot be trusted.
pub const MAX_UNWRAPPABLE_DISPLACEMENT: f64 = 0.25;

/// How a lattice index k = ID − offset is split into grid indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatticeOrder {
    /// k = (ix·n + iy)·n + iz (N-GenIC, GADGET-4).
    XSlowest,
    /// k = (iz·n + iy)·n + ix.
    ZSlowest,
}

/// A mapping from particle ID to lattice site.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LatticeConvention {
    /// Particles per side, n.
    pub n_side: u64,
    /// The smallest ID, which sits at grid index (0, 0, 0).
    pub id_offset: u64,
    /// Index order.
    pub order: LatticeOrder,
    /// Whether sites are at cell centres, q = (i + ½)·L/n, rather than corners.
    pub half_cell: bool,
}

impl LatticeConvention {
    /// Number of lattice sites, n³.
    pub fn n_sites(&self) -> u64 {
        self.n_side.saturating_pow(3)
    }

    /// Grid indices (ix, iy, iz) of an ID, or `None` when the ID is outside the lattice.
    pub fn grid_index(&self, id: u64) -> Option<[u64; 3]> {
        let k = id.checked_sub(self.id_offset)?;
        (k < self.n_sites()).then(|| self.index_of(k))
    }

    fn index_of(&self, k: u64) -> [u64; 3] {
        let n = self.n_side;
        let (slow, mid, fast) = (k / (n * n), (k / n) % n, k % n);
        match self.order {
            LatticeOrder::XSlowest => [slow, mid, fast],
            LatticeOrder::ZSlowest => [fast, mid, slow],
        }
    }

    /// Unperturbed position of an ID in a box of side `box_size` (same units as the result).
    /// IDs outside the lattice wrap around it periodically; check [`Self::grid_index`] first
    /// where that matters.
    pub fn lagrangian_position(&self, id: u64, box_size: f64) -> [f64; 3] {
        let n = self.n_side.max(1);
        let k = id.wrapping_sub(self.id_offset) % n.saturating_pow(3);
        let s = if self.half_cell { 0.5 } else { 0.0 };
        let spacing = box_size / n as f64;
        self.index_of(k).map(|i| (i as f64 + s) * spacing)
    }
}

/// The result of [`check_lattice`]: the best-fitting convention and how far particles are from
/// their sites, in units of the grid spacing L/n (minimum image).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LatticeCheck {
    /// The convention with the smallest rms displacement.
    #[serde(flatten)]
    pub convention: LatticeConvention,
    /// rms |x − q| / spacing.
    pub rms_displacement_over_spacing: f64,
    /// max |x − q| / spacing.
    pub max_displacement_over_spacing: f64,
    /// Fraction of particles with |x − q| < spacing/2.
    pub fraction_within_half_spacing: f64,
    /// Fraction of pairs of lattice neighbours whose order along their axis has reversed
    /// (orbit crossing; see the module docs).
    pub crossed_fraction: f64,
}

impl LatticeCheck {
    /// Whether no orbits have crossed, as in initial conditions: crossed pairs below
    /// [`IC_MAX_CROSSED_FRACTION`] (see the module docs).
    pub fn looks_like_displaced_lattice(&self) -> bool {
        self.crossed_fraction < IC_MAX_CROSSED_FRACTION
    }

    /// The displacement statistics alone.
    pub fn displacements(&self) -> DisplacementStats {
        DisplacementStats {
            n_side: self.convention.n_side as f64,
            rms_over_spacing: self.rms_displacement_over_spacing,
            max_over_spacing: self.max_displacement_over_spacing,
            fraction_within_half_spacing: self.fraction_within_half_spacing,
        }
    }

    /// Unperturbed position of an ID; see [`LatticeConvention::lagrangian_position`].
    pub fn lagrangian_position(&self, id: u64, box_size: f64) -> [f64; 3] {
        self.convention.lagrangian_position(id, box_size)
    }
}

/// How far particles are from their Lagrangian positions q, in units of the mean spacing
/// L/N^⅓ (minimum image), for the lattice or for any other source of q.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisplacementStats {
    /// Mean spacings per box side, N^⅓.
    pub n_side: f64,
    /// rms |x − q| / spacing.
    pub rms_over_spacing: f64,
    /// max |x − q| / spacing.
    pub max_over_spacing: f64,
    /// Fraction of particles with |x − q| below half a spacing (reported, not judged).
    pub fraction_within_half_spacing: f64,
}

impl DisplacementStats {
    /// The statistics of squared minimum-image displacements `d2` (in the box's unit) of
    /// `n_particles` particles in a box of side `box_size`.
    pub fn from_squared(d2: impl Iterator<Item = f64>, n_particles: usize, box_size: f64) -> Self {
        let n_side = (n_particles.max(1) as f64).cbrt();
        let spacing = box_size / n_side;
        let (mut sum, mut max, mut near, mut n) = (0.0, 0.0f64, 0usize, 0usize);
        for d in d2 {
            sum += d;
            max = max.max(d);
            near += usize::from(d < 0.25 * spacing * spacing);
            n += 1;
        }
        let n = n.max(1) as f64;
        Self {
            n_side,
            rms_over_spacing: (sum / n).sqrt() / spacing,
            max_over_spacing: max.sqrt() / spacing,
            fraction_within_half_spacing: near as f64 / n,
        }
    }

    /// Whether the rms displacement is below [`IC_MAX_RMS_DISPLACEMENT`] spacings.
    pub fn is_usual_for_initial_conditions(&self) -> bool {
        self.rms_over_spacing < IC_MAX_RMS_DISPLACEMENT
    }

    /// The largest displacement as a fraction of the box side.
    pub fn max_over_box(&self) -> f64 {
        self.max_over_spacing / self.n_side
    }

    /// Whether some particle moved so far (more than [`MAX_UNWRAPPABLE_DISPLACEMENT`] of the
    /// box) that x − q cannot be unwrapped across the periodic box with confidence.
    pub fn unwrapping_is_ambiguous(&self) -> bool {
        // NaN (a non-finite position) is ambiguous too.
        let unwrappable = self.max_over_box() <= MAX_UNWRAPPABLE_DISPLACEMENT;
        !unwrappable
    }
}

/// The fraction of the pairs of lattice neighbours (site, site + e_a), periodic, whose order
/// along a has reversed: h + S_a(site + e_a) − S_a(site) ≤ 0, with h = `spacing` and S the
/// displacement. `particles` gives each particle's site (i·n + j)·n + k, i along x, and its
/// displacement; pairs with an empty site are left out. One f32 grid at a time, n³ · 4 bytes.
pub fn crossed_fraction<I>(n: usize, spacing: f64, particles: impl Fn() -> I) -> f64
where
    I: Iterator<Item = (usize, [f64; 3])>,
{
    use rayon::prelude::*;
    let sites = n * n * n;
    let (mut crossed, mut pairs) = (0u64, 0u64);
    for axis in 0..3 {
        let mut s = vec![f32::NAN; sites];
        for (site, d) in particles() {
            if let Some(v) = s.get_mut(site) {
                *v = (d[axis] / spacing) as f32;
            }
        }
        let stride = [n * n, n, 1][axis];
        let (c, p) = s
            .par_chunks(n * n)
            .enumerate()
            .map(|(i, plane)| {
                let (mut c, mut p) = (0u64, 0u64);
                for (r, &here) in plane.iter().enumerate() {
                    let site = i * n * n + r;
                    let along = [i, r / n, r % n][axis];
                    let next = if along + 1 == n {
                        site + stride - n * stride
                    } else {
                        site + stride
                    };
                    let there = s[next];
                    if here.is_nan() || there.is_nan() {
                        continue;
                    }
                    p += 1;
                    c += u64::from(1.0 + f64::from(there) - f64::from(here) <= 0.0);
                }
                (c, p)
            })
            .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        crossed += c;
        pairs += p;
    }
    if pairs == 0 {
        return f64::NAN;
    }
    crossed as f64 / pairs as f64
}

/// Integer cube root, if `n` is a perfect cube.
fn cube_root(n: u64) -> Option<u64> {
    let c = (n as f64).cbrt().round() as u64;
    (c.saturating_sub(1)..=c + 1).find(|&m| m.checked_pow(3) == Some(n))
}

/// Squared minimum-image distance, in units of the spacing, between a position (already divided
/// by the spacing) and grid indices; the periodic box is `n` spacings wide.
fn dist2(x: [f64; 3], idx: [u64; 3], shift: f64, n: f64) -> f64 {
    let mut d2 = 0.0;
    for c in 0..3 {
        let mut d = x[c] - (idx[c] as f64 + shift);
        d -= n * (d / n).round();
        d2 += d * d;
    }
    d2
}

/// Checks whether `ids` form a cube lattice and, if so, which convention puts particles closest
/// to their sites. `pos` and `box_size` share a unit. O(N) time, N/8 bytes of scratch.
///
/// Returns `None` when there are no particles, the counts differ, the box is not positive,
/// N is not a cube, or the IDs are not exactly the contiguous range `id_min ..= id_min + N − 1`.
pub fn check_lattice(pos: &[[f64; 3]], ids: &[u64], box_size: f64) -> Option<LatticeCheck> {
    let count = ids.len() as u64;
    if count == 0 || pos.len() != ids.len() || !(box_size.is_finite() && box_size > 0.0) {
        return None;
    }
    let n_side = cube_root(count)?;
    let id_min = *ids.iter().min()?;
    let id_max = *ids.iter().max()?;
    if id_max - id_min != count - 1 {
        return None;
    }
    // count IDs within a range of count values: contiguous iff none repeats.
    let mut seen = vec![0u64; ids.len().div_ceil(64)];
    for &id in ids {
        let k = id - id_min;
        let (word, bit) = ((k / 64) as usize, 1u64 << (k % 64));
        if seen[word] & bit != 0 {
            return None;
        }
        seen[word] |= bit;
    }

    let candidates = [
        (LatticeOrder::XSlowest, false),
        (LatticeOrder::XSlowest, true),
        (LatticeOrder::ZSlowest, false),
        (LatticeOrder::ZSlowest, true),
    ]
    .map(|(order, half_cell)| LatticeConvention {
        n_side,
        id_offset: id_min,
        order,
        half_cell,
    });
    let spacing = box_size / n_side as f64;
    let nf = n_side as f64;
    let scaled = |p: &[f64; 3]| p.map(|x| x / spacing);
    let mut sums = [0.0f64; 4];
    for (p, &id) in pos.iter().zip(ids) {
        let x = scaled(p);
        let k = id - id_min;
        for (sum, conv) in sums.iter_mut().zip(&candidates) {
            let shift = if conv.half_cell { 0.5 } else { 0.0 };
            *sum += dist2(x, conv.index_of(k), shift, nf);
        }
    }
    let best = (0..4)
        .min_by(|&a, &b| sums[a].total_cmp(&sums[b]))
        .unwrap_or(0);
    let conv = candidates[best];
    let shift = if conv.half_cell { 0.5 } else { 0.0 };
    let mut max2 = 0.0f64;
    let mut within = 0u64;
    for (p, &id) in pos.iter().zip(ids) {
        let d2 = dist2(scaled(p), conv.index_of(id - id_min), shift, nf);
        max2 = max2.max(d2);
        within += u64::from(d2 < 0.25);
    }
    let n = n_side as usize;
    let crossed = crossed_fraction(n, spacing, || {
        pos.iter().zip(ids).map(move |(p, &id)| {
            let g = conv.index_of(id - id_min);
            let site = (g[0] as usize * n + g[1] as usize) * n + g[2] as usize;
            let d = [0, 1, 2].map(|c| {
                let q = (g[c] as f64 + shift) * spacing;
                crate::periodic::min_image(p[c] - q, box_size)
            });
            (site, d)
        })
    });
    Some(LatticeCheck {
        convention: conv,
        rms_displacement_over_spacing: (sums[best] / count as f64).sqrt(),
        max_displacement_over_spacing: max2.sqrt(),
        fraction_within_half_spacing: within as f64 / count as f64,
        crossed_fraction: crossed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lattice(n: u64, order: LatticeOrder, half_cell: bool, offset: u64) -> Vec<([f64; 3], u64)> {
        let conv = LatticeConvention {
            n_side: n,
            id_offset: offset,
            order,
            half_cell,
        };
        // Reverse order so that file order differs from ID order.
        (0..n * n * n)
            .rev()
            .map(|k| {
                let id = k + offset;
                let mut q = conv.lagrangian_position(id, 100.0);
                // A small deterministic displacement, wrapping across the box edge for some.
                q[0] = (q[0] - 0.3 * ((k % 7) as f64 - 3.0)).rem_euclid(100.0);
                (q, id)
            })
            .collect()
    }

    #[test]
    fn finds_every_convention() {
        for order in [LatticeOrder::XSlowest, LatticeOrder::ZSlowest] {
            for half in [false, true] {
                let (pos, ids): (Vec<_>, Vec<_>) = lattice(6, order, half, 17).into_iter().unzip();
                let c = check_lattice(&pos, &ids, 100.0).expect("a lattice");
                assert_eq!(c.convention.order, order);
                assert_eq!(c.convention.half_cell, half);
                assert_eq!(c.convention.id_offset, 17);
                assert_eq!(c.convention.n_side, 6);
                assert!(c.looks_like_displaced_lattice());
                assert!(c.max_displacement_over_spacing < 0.9 * 6.0 / 100.0 + 1e-12);
            }
        }
    }

    #[test]
    fn rejects_non_lattices() {
        let (pos, mut ids): (Vec<_>, Vec<_>) = lattice(4, LatticeOrder::XSlowest, false, 1)
            .into_iter()
            .unzip();
        assert!(
            check_lattice(&pos[1..], &ids[1..], 100.0).is_none(),
            "not a cube"
        );
        assert!(check_lattice(&pos, &ids, 0.0).is_none(), "bad box");
        ids[3] = ids[4];
        assert!(check_lattice(&pos, &ids, 100.0).is_none(), "duplicate ID");
        ids[3] = 1000;
        assert!(check_lattice(&pos, &ids, 100.0).is_none(), "gap in IDs");
        assert!(check_lattice(&[], &[], 100.0).is_none());
    }

    #[test]
    fn one_particle_past_its_neighbour_is_one_crossed_pair() {
        let n = 4usize;
        let (l, h) = (100.0, 25.0);
        let conv = LatticeConvention {
            n_side: n as u64,
            id_offset: 1,
            order: LatticeOrder::XSlowest,
            half_cell: false,
        };
        let ids: Vec<u64> = (1..=64).collect();
        let mut pos: Vec<[f64; 3]> = ids
            .iter()
            .map(|&id| conv.lagrangian_position(id, l))
            .collect();
        let c = check_lattice(&pos, &ids, l).unwrap();
        assert_eq!(c.crossed_fraction, 0.0);
        // Site (1, 2, 3) moves 1.2 spacings along +x, past (2, 2, 3): 1 of the 3·4³ pairs.
        let k = (4 + 2) * 4 + 3;
        pos[k][0] += 1.2 * h;
        let c = check_lattice(&pos, &ids, l).unwrap();
        assert_eq!(c.crossed_fraction, 1.0 / 192.0);
        assert!(!c.looks_like_displaced_lattice());
        // Across the periodic edge: site (3, 0, 0) moved past (0, 0, 0) through x = L.
        pos[k][0] -= 1.2 * h;
        let k = 3 * 16;
        pos[k][0] = (pos[k][0] + 1.2 * h).rem_euclid(l);
        let c = check_lattice(&pos, &ids, l).unwrap();
        assert_eq!(c.crossed_fraction, 1.0 / 192.0);
    }

    #[test]
    fn grid_index_bounds() {
        let c = LatticeConvention {
            n_side: 2,
            id_offset: 5,
            order: LatticeOrder::ZSlowest,
            half_cell: false,
        };
        assert_eq!(c.grid_index(4), None);
        assert_eq!(c.grid_index(5), Some([0, 0, 0]));
        assert_eq!(c.grid_index(6), Some([1, 0, 0]));
        assert_eq!(c.grid_index(9), Some([0, 0, 1]));
        assert_eq!(c.grid_index(13), None);
        assert_eq!(cube_root(27), Some(3));
        assert_eq!(cube_root(28), None);
        assert_eq!(cube_root(1), Some(1));
    }
}
