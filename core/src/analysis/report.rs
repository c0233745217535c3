//! Histograms (Figs 1–4, 6–8, 10), the evolution of the true spin (Figs 5, 9) and the
//! subsamples the paper's text quotes.

use crate::stats::{angle_deg, norm_ratio, percentile};

use super::document::{
    Band, Evolution, EvolutionPoint, Histogram, LateEvolution, PowerLawFit, SubsampleRows,
    Subsamples,
};
use super::per_halo::PerHaloRecord;
use super::spec::ShearMethod;
use super::tables::{Inputs, Prediction, Series, ic_rows};

/// Amplitude-ratio bins: 0.1 dex from 10⁻³ to 10³.
fn ratio_edges() -> Vec<f64> {
    (-30..=30).map(|k| 10f64.powf(k as f64 / 10.0)).collect()
}

/// Angle bins: 5° from 0° to 180°.
fn angle_edges() -> Vec<f64> {
    (0..=36).map(|k| 5.0 * k as f64).collect()
}

/// Counts of the finite `values` in the bins `edges` (each bin [lo, hi), the last one closed),
/// with the numbers below and above.
fn bin(values: &[f64], edges: &[f64]) -> (Vec<usize>, usize, usize) {
    let mut counts = vec![0; edges.len() - 1];
    let (mut below, mut above) = (0, 0);
    let last = edges[edges.len() - 1];
    for &v in values.iter().filter(|v| v.is_finite()) {
        if v < edges[0] {
            below += 1;
        } else if v > last {
            above += 1;
        } else {
            let k = edges.partition_point(|&e| e <= v).saturating_sub(1);
            let last_bin = counts.len() - 1;
            counts[k.min(last_bin)] += 1;
        }
    }
    (counts, below, above)
}

/// The expected counts per angle bin for n random orientations: n (cos θ_a − cos θ_b)/2.
fn random_angles(edges: &[f64], n: usize) -> Vec<f64> {
    edges
        .windows(2)
        .map(|w| n as f64 * 0.5 * (w[0].to_radians().cos() - w[1].to_radians().cos()))
        .collect()
}

/// One amplitude and one angle histogram per series.
pub(super) fn histograms(series: &[Series]) -> Vec<Histogram> {
    let (re, ae) = (ratio_edges(), angle_edges());
    let mut out = Vec::new();
    for s in series {
        let (counts, below, above) = bin(&s.amplitude, &re);
        out.push(Histogram {
            table: "amplitude".into(),
            key: s.key.clone(),
            figure: s.figure_amplitude.map(Into::into),
            edges: re.clone(),
            counts,
            below,
            above,
            random: None,
        });
        if s.angle_repeats {
            continue;
        }
        let n = s.angle.iter().filter(|v| v.is_finite()).count();
        let (counts, below, above) = bin(&s.angle, &ae);
        out.push(Histogram {
            table: "angle".into(),
            key: s.key.clone(),
            figure: s.figure_angle.map(Into::into),
            edges: ae.clone(),
            counts,
            below,
            above,
            random: Some(random_angles(&ae, n)),
        });
    }
    out
}

fn band(values: &[f64]) -> Option<Band> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(Band {
        n: v.len(),
        mean: v.iter().sum::<f64>() / v.len() as f64,
        p50: percentile(&v, 50.0),
        p15_9: percentile(&v, 15.9),
        p84_1: percentile(&v, 84.1),
    })
}

/// Least squares of ln y = ln A + p ln x over points with x, y > 0; `None` for fewer than two.
fn power_law_fit(points: &[(f64, f64)]) -> Option<PowerLawFit> {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| *x > 0.0 && *y > 0.0 && x.is_finite() && y.is_finite())
        .map(|(x, y)| (x.ln(), y.ln()))
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let (sx, sy) = pts.iter().fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let (mx, my) = (sx / n, sy / n);
    let sxx: f64 = pts.iter().map(|(x, _)| (x - mx).powi(2)).sum();
    if sxx == 0.0 {
        return None;
    }
    let sxy: f64 = pts.iter().map(|(x, y)| (x - mx) * (y - my)).sum();
    let p = sxy / sxx;
    let ln_a = my - p * mx;
    let rms = (pts
        .iter()
        .map(|(x, y)| (y - ln_a - p * x).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Some(PowerLawFit {
        amplitude: ln_a.exp(),
        exponent: p,
        n_points: pts.len(),
        rms_log_residual: rms,
    })
}

/// Figs 5 and 9: the true spin at every snapshot against the selection and IC spins.
pub(super) fn evolution(inp: &Inputs) -> Evolution {
    let (ic, sel) = (inp.roles.ic, inp.roles.select);
    let t_sel = inp.t_sel;
    let mut points = Vec::new();
    for &s in inp.timeline {
        let per_halo =
            |f: &dyn Fn(&PerHaloRecord) -> f64| -> Vec<f64> { inp.records.iter().map(f).collect() };
        let t = inp.clock.t_over_t0(inp.snaps[s].meta.scale_factor);
        points.push(EvolutionPoint {
            label: inp.snaps[s].label.clone(),
            z: inp.z(s),
            t_over_t_select: t / t_sel,
            ratio_to_select: band(&per_halo(&|p| norm_ratio(&p.l_true[s], &p.l_true[sel]))),
            ratio_to_ic: band(&per_halo(&|p| norm_ratio(&p.l_true[s], &p.l_true[ic]))),
            angle_to_select_deg: band(&per_halo(&|p| angle_deg(&p.l_true[s], &p.l_true[sel]))),
            angle_to_ic_deg: band(&per_halo(&|p| angle_deg(&p.l_true[s], &p.l_true[ic]))),
            linear_growth_from_ic: inp.growth_to(s),
        });
    }
    // The paper's forms: θ(t, t0) = A (1 − t/t0)^α and θ(t, t_i) = A (t/t0)^β, fitted to the
    // mean angles (the point where the angle vanishes by definition is left out).
    let to_select: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.t_over_t_select < 1.0)
        .filter_map(|p| Some((1.0 - p.t_over_t_select, p.angle_to_select_deg?.mean)))
        .collect();
    let to_ic: Vec<(f64, f64)> = points
        .iter()
        .skip(1)
        .filter(|p| p.t_over_t_select <= 1.0)
        .filter_map(|p| Some((p.t_over_t_select, p.angle_to_ic_deg?.mean)))
        .collect();
    // The last three snapshots up to the selection one, all after the ICs (paper: z = 0.6,
    // 0.2, 0).
    let upto: Vec<usize> = inp
        .timeline
        .iter()
        .copied()
        .filter(|&s| s != ic)
        .take_while(|&s| s != sel)
        .chain([sel])
        .collect();
    let late = (upto.len() >= 3).then(|| {
        let last3 = [
            upto[upto.len() - 3],
            upto[upto.len() - 2],
            upto[upto.len() - 1],
        ];
        let weak = inp.spec.subsamples.weak_evolution;
        let mag = |p: &PerHaloRecord, s: usize| {
            let l = p.l_true[s];
            (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt()
        };
        let n = inp.records.len() as f64;
        let (mut falling, mut rising, mut weak_n) = (Vec::new(), Vec::new(), 0usize);
        for p in inp.records {
            let [a, b, c] = last3.map(|s| mag(p, s));
            if a > b && b > c {
                falling.push(1.0 - c / a);
            } else if a < b && b < c {
                rising.push(c / a - 1.0);
            }
            weak_n += usize::from((c / a - 1.0).abs() < weak);
        }
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        LateEvolution {
            labels: last3.map(|s| inp.snaps[s].label.clone()),
            fraction_falling: falling.len() as f64 / n,
            mean_loss: mean(&falling),
            fraction_rising: rising.len() as f64 / n,
            mean_gain: mean(&rising),
            fraction_weak: weak_n as f64 / n,
            weak_threshold: weak,
        }
    });
    Evolution {
        angle_to_select_fit: power_law_fit(&to_select),
        angle_to_ic_fit: power_law_fit(&to_ic),
        points,
        late,
    }
}

fn subsample(
    series: &[Series],
    mask: &[bool],
    methods: &[String],
    selection: String,
) -> SubsampleRows {
    let n_haloes = mask.iter().filter(|m| **m).count();
    let (amplitude, angle) = ic_rows(series, mask, methods);
    SubsampleRows {
        selection,
        n_haloes,
        fraction: n_haloes as f64 / mask.len().max(1) as f64,
        amplitude,
        angle,
    }
}

/// The fraction of `pairs` (second order, with third order) where the second is better.
fn fraction_improved(pairs: impl Iterator<Item = (f64, f64)>) -> Option<f64> {
    let (mut n, mut better) = (0usize, 0usize);
    for (two, three) in pairs {
        if two.is_finite() && three.is_finite() {
            n += 1;
            better += usize::from(three < two);
        }
    }
    (n > 0).then(|| better as f64 / n as f64)
}

/// §§5–6 subsamples.
pub(super) fn subsamples(inp: &Inputs, series: &[Series]) -> Subsamples {
    let cfg = &inp.spec.subsamples;
    let n = inp.records.len();
    let all: Vec<String> = inp.ic_predictions().iter().map(|p| p.name()).collect();
    let ic = inp.roles.ic;
    let ic_series = |p: Prediction| {
        let name = p.name();
        series.iter().find(|s| s.at_ic && s.key.method == name)
    };
    let tophat = Prediction::Second(ShearMethod::Tophat);
    // The paper's standard TTT: the top-hat method, or the first one asked for.
    let primary = ic_series(tophat).or_else(|| series.iter().find(|s| s.at_ic));

    let large: Vec<bool> = inp
        .records
        .iter()
        .map(|p| p.n_particles >= cfg.large_min_particles)
        .collect();
    let good: Vec<bool> = (0..n)
        .map(|i| primary.is_some_and(|s| s.angle[i] <= cfg.good_angle_deg))
        .collect();
    let bad: Vec<bool> = (0..n)
        .map(|i| primary.is_some_and(|s| s.angle[i] > cfg.good_angle_deg))
        .collect();
    let both = (0..n)
        .filter(|&i| {
            primary.is_some_and(|s| {
                s.angle[i] <= cfg.good_angle_deg
                    && (s.amplitude[i] - 1.0).abs() < cfg.good_amplitude
            })
        })
        .count() as f64
        / n.max(1) as f64;

    // Deciles of |L_true(t_ic)| / M.
    let j: Vec<f64> = inp
        .records
        .iter()
        .map(|p| {
            let l = p.l_true[ic];
            (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt() / p.mass
        })
        .collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| j[a].total_cmp(&j[b]).then(a.cmp(&b)));
    let deciles = (0..10)
        .map(|d| {
            let mut mask = vec![false; n];
            for &i in &order[d * n / 10..(d + 1) * n / 10] {
                mask[i] = true;
            }
            let lo = order.get(d * n / 10).map_or(f64::NAN, |&i| j[i]);
            let hi = order
                .get(((d + 1) * n / 10).saturating_sub(1))
                .map_or(f64::NAN, |&i| j[i]);
            subsample(
                series,
                &mask,
                &all,
                format!(
                    "decile {} of |L_true(t_ic)|/M: {lo:.4e} to {hi:.4e} Mpc/h km/s",
                    d + 1
                ),
            )
        })
        .collect();

    let (two, three) = (ic_series(tophat), ic_series(Prediction::WithThird));
    let (mut severe_over, mut severe_under, mut amplitude_good) = (None, None, None);
    let (mut severe_improved, mut misaligned_improved, mut aligned_improved) = (None, None, None);
    if let (Some(two), Some(three)) = (two, three) {
        let f = cfg.severe_factor;
        let over: Vec<bool> = two.amplitude.iter().map(|&r| r > f).collect();
        let under: Vec<bool> = two.amplitude.iter().map(|&r| r < 1.0 / f).collect();
        let fine: Vec<bool> = two
            .amplitude
            .iter()
            .map(|&r| (r - 1.0).abs() < cfg.good_amplitude)
            .collect();
        let pair = [tophat.name(), Prediction::WithThird.name()];
        severe_over = Some(subsample(
            series,
            &over,
            &pair,
            format!("second-order top-hat L_model/L_true > {f}"),
        ));
        severe_under = Some(subsample(
            series,
            &under,
            &pair,
            format!("second-order top-hat L_model/L_true < 1/{f}"),
        ));
        amplitude_good = Some(subsample(
            series,
            &fine,
            &pair,
            format!(
                "second-order top-hat L_model/L_true within {} of 1",
                cfg.good_amplitude
            ),
        ));
        let log_err = |r: f64| r.ln().abs();
        severe_improved = fraction_improved(
            (0..n)
                .filter(|&i| over[i] || under[i])
                .map(|i| (log_err(two.amplitude[i]), log_err(three.amplitude[i]))),
        );
        let mis = cfg.misaligned_angle_deg;
        misaligned_improved = fraction_improved(
            (0..n)
                .filter(|&i| two.angle[i] > mis)
                .map(|i| (two.angle[i], three.angle[i])),
        );
        aligned_improved = fraction_improved(
            (0..n)
                .filter(|&i| two.angle[i] <= mis)
                .map(|i| (two.angle[i], three.angle[i])),
        );
    }
    let primary_name = primary.map_or("none", |s| s.key.method.as_str());
    Subsamples {
        large: subsample(
            series,
            &large,
            &all,
            format!("N_bound ≥ {}", cfg.large_min_particles),
        ),
        direction_good: subsample(
            series,
            &good,
            &all,
            format!(
                "{primary_name} direction within {}° at t_ic",
                cfg.good_angle_deg
            ),
        ),
        direction_bad: subsample(
            series,
            &bad,
            &all,
            format!(
                "{primary_name} direction off by more than {}° at t_ic",
                cfg.good_angle_deg
            ),
        ),
        fraction_good_direction_and_amplitude: both,
        specific_angular_momentum_deciles: deciles,
        severe_over,
        severe_under,
        amplitude_good,
        severe_improved_by_third_order: severe_improved,
        misaligned_improved_by_third_order: misaligned_improved,
        aligned_improved_by_third_order: aligned_improved,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_orientations_fill_the_bins_by_solid_angle() {
        let edges = angle_edges();
        let r = random_angles(&edges, 1000);
        assert!((r.iter().sum::<f64>() - 1000.0).abs() < 1e-9);
        // Symmetric about 90°, and the 85–90° bin holds sin-weighted most.
        assert!((r[0] - r[35]).abs() < 1e-9);
        assert!(r[17] > r[0]);
    }

    #[test]
    fn bins_count_every_finite_value_once() {
        let edges = [0.0, 1.0, 2.0];
        let (c, lo, hi) = bin(&[-1.0, 0.0, 0.5, 1.0, 2.0, 3.0, f64::NAN], &edges);
        assert_eq!((c, lo, hi), (vec![2, 2], 1, 1));
    }

    #[test]
    fn power_laws_are_recovered() {
        let pts: Vec<(f64, f64)> = [0.1, 0.3, 0.5, 0.9]
            .iter()
            .map(|&x: &f64| (x, 41.0 * x.powf(0.55)))
            .collect();
        let fit = power_law_fit(&pts).unwrap();
        assert!((fit.amplitude - 41.0).abs() < 1e-9 && (fit.exponent - 0.55).abs() < 1e-12);
        assert!(power_law_fit(&pts[..1]).is_none());
    }
}
