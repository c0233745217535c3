//! Sample statistics in the form the paper's tables use.
//!
//! Percentiles interpolate linearly between order statistics: the p-th percentile of n sorted
//! values is at fractional index (p/100)(n − 1) (numpy's default, Hyndman & Fan's type 7). The
//! scatter is half the central 68.3 % range, (p84.1 − p15.9)/2.

/// The summary columns of one table row.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Number of values.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// 2.5th percentile.
    pub p2_5: f64,
    /// 15.9th percentile.
    pub p15_9: f64,
    /// Median.
    pub p50: f64,
    /// 84.1st percentile.
    pub p84_1: f64,
    /// 97.5th percentile.
    pub p97_5: f64,
    /// (p84.1 − p15.9)/2.
    pub scatter: f64,
}

/// The p-th percentile (0–100) of `sorted` (ascending, non-empty) by linear interpolation.
///
/// # Panics
/// If `sorted` is empty.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    assert!(!sorted.is_empty(), "percentile of an empty sample");
    let pos = (p / 100.0).clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let frac = pos - lo as f64;
    sorted[lo] + frac * (sorted[hi] - sorted[lo])
}

/// The summary of `values`, or `None` when there are no finite values (non-finite values are
/// left out and not counted).
pub fn summarize(values: &[f64]) -> Option<Summary> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let p = |q| percentile(&v, q);
    let (p15_9, p84_1) = (p(15.9), p(84.1));
    Some(Summary {
        n: v.len(),
        mean: v.iter().sum::<f64>() / v.len() as f64,
        p2_5: p(2.5),
        p15_9,
        p50: p(50.0),
        p84_1,
        p97_5: p(97.5),
        scatter: 0.5 * (p84_1 - p15_9),
    })
}

/// The angle between two vectors in degrees, from atan2(|a × b|, a · b) so that it is accurate
/// near 0° and 180°; `NaN` if either vector is zero.
pub fn angle_deg(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let cross = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let c = cross.iter().map(|x| x * x).sum::<f64>().sqrt();
    let d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    if a.iter().all(|&x| x == 0.0) || b.iter().all(|&x| x == 0.0) {
        return f64::NAN;
    }
    c.atan2(d).to_degrees()
}

/// |a| / |b|.
pub fn norm_ratio(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let n = |v: &[f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    n(a) / n(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_interpolate_like_numpy() {
        let v = [1.0, 2.0, 3.0, 4.0];
        // numpy.percentile([1, 2, 3, 4], [0, 25, 50, 84.1, 100]) = 1, 1.75, 2.5, 3.523, 4.
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert!((percentile(&v, 25.0) - 1.75).abs() < 1e-15);
        assert!((percentile(&v, 50.0) - 2.5).abs() < 1e-15);
        assert!((percentile(&v, 84.1) - 3.523).abs() < 1e-12);
        assert_eq!(percentile(&v, 100.0), 4.0);
        let s = summarize(&[3.0, f64::NAN, 1.0, 2.0]).unwrap();
        assert_eq!((s.n, s.p50, s.mean), (3, 2.0, 2.0));
        assert!(summarize(&[f64::NAN]).is_none());
    }

    #[test]
    fn angles_are_accurate_at_the_ends() {
        assert!((angle_deg(&[1.0, 0.0, 0.0], &[0.0, 2.0, 0.0]) - 90.0).abs() < 1e-12);
        assert!(angle_deg(&[1.0, 1e-9, 0.0], &[1.0, 0.0, 0.0]) > 0.0);
        assert!((angle_deg(&[1.0, 0.0, 0.0], &[-3.0, 0.0, 0.0]) - 180.0).abs() < 1e-12);
        assert!(angle_deg(&[0.0; 3], &[1.0, 0.0, 0.0]).is_nan());
    }
}
