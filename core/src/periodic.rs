//! Periodic-box geometry: minimum images and unwrapping.

/// The minimum-image separation of `dx` in a periodic box of side `box_size`: the value in
/// [−L/2, L/2] congruent to `dx`.
#[inline]
pub fn min_image(dx: f64, box_size: f64) -> f64 {
    dx - box_size * (dx / box_size).round()
}

/// The minimum-image separation vector b − a.
#[inline]
pub fn separation(a: &[f64; 3], b: &[f64; 3], box_size: f64) -> [f64; 3] {
    [0, 1, 2].map(|d| min_image(b[d] - a[d], box_size))
}

/// Positions unwrapped around `reference`: each is replaced by its periodic image nearest to
/// the reference, so that a group straddling the boundary becomes contiguous.
pub fn unwrap_around(pos: &[[f64; 3]], reference: &[f64; 3], box_size: f64) -> Vec<[f64; 3]> {
    pos.iter()
        .map(|p| {
            let s = separation(reference, p, box_size);
            [
                reference[0] + s[0],
                reference[1] + s[1],
                reference[2] + s[2],
            ]
        })
        .collect()
}

/// `x` wrapped into [0, L), guarding against `rem_euclid` rounding up to L.
#[inline]
pub fn wrap(x: f64, box_size: f64) -> f64 {
    // The common case, inside the box already, without the division: the same value.
    if (0.0..box_size).contains(&x) {
        return x;
    }
    let r = x.rem_euclid(box_size);
    if r >= box_size { 0.0 } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_image_is_the_nearest_copy() {
        assert_eq!(min_image(0.9, 1.0), 0.9 - 1.0);
        assert_eq!(min_image(-0.3, 1.0), -0.3);
        assert!((min_image(2.2, 1.0) - 0.2).abs() < 1e-15);
        let u = unwrap_around(&[[0.95, 0.5, 0.02]], &[0.05, 0.5, 0.98], 1.0);
        assert!((u[0][0] + 0.05).abs() < 1e-15 && (u[0][2] - 1.02).abs() < 1e-15);
        assert_eq!(wrap(-1e-300, 1.0), 0.0);
    }
}
