//! Linear spin growth in time and the stopping fractions, given or calibrated.

use crate::cosmology::Cosmology;
use crate::stats::norm_ratio;

use super::document::StoppingResult;
use super::per_halo::PerHaloRecord;
use super::spec::{Fraction, JobSpec, StoppingRule};

/// Points of the a²Ḋ-against-t table outside Einstein–de Sitter.
const TABLE_POINTS: usize = 4096;

/// The TTT growth factor a²Ḋ as a function of t/t0, relative to the IC time. Exact (∝ t) in
/// Einstein–de Sitter; otherwise ln(a²Ḋ) is tabulated against ln t from a thousandth of the IC
/// scale factor to the selection one and interpolated linearly (relative error below 1e-6),
/// because calibration evaluates it for every halo at every bisection step.
pub(super) struct GrowthClock {
    eds: bool,
    /// The selection snapshot's scale factor.
    a_sel: f64,
    t_ic: f64,
    /// (ln t, ln G/G_ic), ascending in t.
    table: Vec<(f64, f64)>,
    cosmo: Cosmology,
}

impl GrowthClock {
    pub(super) fn new(cosmo: &Cosmology, a_ic: f64, a_sel: f64) -> Self {
        let eds = cosmo.is_einstein_de_sitter();
        let t_ic = cosmo.time_over_t0(a_ic);
        let table = if eds {
            Vec::new()
        } else {
            let g_ic = cosmo.ttt_growth(a_ic);
            let (lo, hi) = ((1e-3 * a_ic).ln(), a_sel.ln());
            (0..TABLE_POINTS)
                .map(|i| {
                    let a = (lo + (hi - lo) * i as f64 / (TABLE_POINTS - 1) as f64).exp();
                    (
                        cosmo.time_over_t0(a).ln(),
                        (cosmo.ttt_growth(a) / g_ic).ln(),
                    )
                })
                .collect()
        };
        Self {
            eds,
            a_sel,
            t_ic,
            table,
            cosmo: *cosmo,
        }
    }

    pub(super) fn t_over_t0(&self, a: f64) -> f64 {
        self.cosmo.time_over_t0(a)
    }

    /// a²Ḋ at t/t0 = `t` over its IC value. Times before the table's start scale as the
    /// matter-dominated t; times past its end (after selection, never needed) are clamped.
    pub(super) fn growth_until(&self, t: f64) -> f64 {
        if self.eds {
            return t / self.t_ic;
        }
        let x = t.ln();
        let (first, last) = (self.table[0], self.table[self.table.len() - 1]);
        if x <= first.0 {
            return (first.1 + (x - first.0)).exp();
        }
        if x >= last.0 {
            return last.1.exp();
        }
        let k = self
            .table
            .partition_point(|p| p.0 <= x)
            .clamp(1, self.table.len() - 1);
        let (p, q) = (self.table[k - 1], self.table[k]);
        (p.1 + (q.1 - p.1) * (x - p.0) / (q.0 - p.0)).exp()
    }

    /// The redshift at t/t0 = `t`.
    pub(super) fn redshift_at(&self, t: f64) -> f64 {
        1.0 / self.cosmo.scale_factor_at_t_over_t0(t) - 1.0
    }
}

/// t_stop = min(f · t_x, t_sel); an undefined t_x (never collapses) grows until t_sel.
pub(super) fn stop_time(f: f64, t_x: Option<f64>, t_sel: f64) -> f64 {
    t_x.map_or(t_sel, |t| (f * t).min(t_sel))
}

/// The median over haloes of `amp · growth(t_stop)` for fraction f.
fn median_ratio(
    clock: &GrowthClock,
    amp: &[Option<f64>],
    t_x: &[Option<f64>],
    t_sel: f64,
    f: f64,
) -> f64 {
    let mut v: Vec<f64> = amp
        .iter()
        .zip(t_x)
        .filter_map(|(a, t)| a.map(|a| a * clock.growth_until(stop_time(f, *t, t_sel))))
        .filter(|x| x.is_finite())
        .collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    crate::stats::percentile(&v, 50.0)
}

/// The fraction f for which the median of `amp · growth(min(f t_x, t_sel))` is 1, where `amp`
/// is |L_model(t_ic)| / |L_true(t_sel)| per halo; `None` when no f in [1e-6, 1e6] reaches it
/// (the median is non-decreasing in f, so bisection in ln f finds it when it exists).
pub(super) fn calibrate(
    clock: &GrowthClock,
    amp: &[Option<f64>],
    t_x: &[Option<f64>],
    t_sel: f64,
) -> Option<f64> {
    let m = |f: f64| median_ratio(clock, amp, t_x, t_sel, f) - 1.0;
    let (mut lo, mut hi) = (1e-6f64.ln(), 1e6f64.ln());
    let (m_lo, m_hi) = (m(lo.exp()), m(hi.exp()));
    if !(m_lo <= 0.0 && m_hi >= 0.0) {
        return None;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if m(mid.exp()) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(hi.exp())
}

/// The stopping fraction of every rule and method of the spec, in that order: given, or
/// calibrated against the true spins at the selection snapshot `select`; a warning for each
/// that cannot be calibrated.
pub(super) fn stopping_fractions(
    spec: &JobSpec,
    records: &[PerHaloRecord],
    (select, select_label): (usize, &str),
    clock: &GrowthClock,
    warnings: &mut Vec<String>,
) -> Vec<StoppingResult> {
    let t_sel = clock.t_over_t0(clock.a_sel);
    let mut stopping = Vec::new();
    for rule in &spec.stopping {
        let t_x: Vec<Option<f64>> = records.iter().map(|r| r.stopping_time(rule.rule)).collect();
        for &method in &spec.shear_methods {
            let amp: Vec<Option<f64>> = records
                .iter()
                .map(|r| {
                    r.l_model
                        .get(method)
                        .map(|l| norm_ratio(&l, &r.l_true[select]))
                })
                .collect();
            let (fraction, calibrated) = match rule.fraction {
                Fraction::Value(f) => (Some(f), false),
                Fraction::Calibrate => (calibrate(clock, &amp, &t_x, t_sel), true),
            };
            if fraction.is_none() {
                warnings.push(format!(
                    "{} with {}: no stopping fraction brings the median of L_model/L_true at \
                     {:?} to 1 (growth until then stays below it); its rows are left out",
                    method.name(),
                    rule.rule.row_name(),
                    select_label
                ));
            }
            let n_until_selection = match fraction {
                Some(f) => t_x
                    .iter()
                    .filter(|t| t.is_none_or(|t| f * t >= t_sel))
                    .count(),
                None => 0,
            };
            stopping.push(StoppingResult {
                rule: rule.rule.row_name().into(),
                method: method.name().into(),
                fraction,
                calibrated,
                z_stop: match (rule.rule, fraction) {
                    (StoppingRule::Fixed, Some(f)) => Some(clock.redshift_at(f)),
                    _ => None,
                },
                n_until_selection,
            });
        }
    }
    stopping
}
