//! Whether particle IDs follow an N-GenIC-style lattice, and which convention maps an ID to its
//! unperturbed (Lagrangian) grid position.
//!
//! N = n³ particles with contiguous IDs from `id_offset` sit, before displacement, on the grid
//! site k = ID − id_offset, decoded with either x or z as the slowest index, at
//! q = (i + s)·L/n with s = 0 or ½. The convention is chosen as the one for which the
//! minimum-image displacements x − q are smallest in the rms.

/// Fraction of particles within half a grid spacing of their site above which a snapshot looks
/// like a displaced lattice (initial conditions rather than an evolved state).
pub const DISPLACED_LATTICE_MIN_FRACTION: f64 = 0.99;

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
}

impl LatticeCheck {
    /// Whether almost every particle is still near its site
    /// (fraction ≥ [`DISPLACED_LATTICE_MIN_FRACTION`]): initial conditions or an early output.
    pub fn looks_like_displaced_lattice(&self) -> bool {
        self.fraction_within_half_spacing >= DISPLACED_LATTICE_MIN_FRACTION
    }

    /// Unperturbed position of an ID; see [`LatticeConvention::lagrangian_position`].
    pub fn lagrangian_position(&self, id: u64, box_size: f64) -> [f64; 3] {
        self.convention.lagrangian_position(id, box_size)
    }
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
    Some(LatticeCheck {
        convention: conv,
        rms_displacement_over_spacing: (sums[best] / count as f64).sqrt(),
        max_displacement_over_spacing: max2.sqrt(),
        fraction_within_half_spacing: within as f64 / count as f64,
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
