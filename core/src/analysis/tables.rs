//! The comparisons of Tables 1 and 2: one per-halo series of amplitude ratios and angles per
//! row, in the paper's order, and their summaries.

use crate::stats::{angle_deg, norm_ratio, summarize};

use super::document::{ANGLE_STOPPING_NOTE, NO_STOPPING, Row, RowKey, StoppingResult, Tables};
use super::growth::{GrowthClock, stop_time};
use super::inputs::LabelledMeta;
use super::per_halo::PerHaloRecord;
use super::roles::{Roles, nominal_redshift};
use super::spec::{JobSpec, ShearMethod, StoppingRule};

/// Everything the statistics need.
pub(super) struct Inputs<'a> {
    pub snaps: &'a [LabelledMeta],
    pub roles: &'a Roles,
    /// The IC, intermediate and selection snapshots in time order.
    pub timeline: &'a [usize],
    pub spec: &'a JobSpec,
    pub records: &'a [PerHaloRecord],
    pub stopping: &'a [StoppingResult],
    pub clock: &'a GrowthClock,
    pub t_sel: f64,
}

impl Inputs<'_> {
    pub(super) fn z(&self, s: usize) -> f64 {
        nominal_redshift(&self.snaps[s].label, &self.snaps[s].meta)
    }

    /// Linear growth a²Ḋ from the IC time to snapshot s.
    pub(super) fn growth_to(&self, s: usize) -> f64 {
        let a = self.snaps[s].meta.scale_factor;
        self.clock.growth_until(self.clock.t_over_t0(a))
    }

    /// The IC-time spin of a prediction for halo i.
    pub(super) fn model(&self, prediction: Prediction, i: usize) -> Option<[f64; 3]> {
        let r = &self.records[i];
        match prediction {
            Prediction::Second(method) => r.l_model.get(method),
            Prediction::WithThird => {
                let [a, b] = [r.l_model.get(ShearMethod::Tophat)?, r.l_third?];
                Some([a[0] + b[0], a[1] + b[1], a[2] + b[2]])
            }
        }
    }

    /// The IC-time predictions in row order: each method, with the third-order one after the
    /// top-hat.
    pub(super) fn ic_predictions(&self) -> Vec<Prediction> {
        let mut out = Vec::new();
        for &m in &self.spec.shear_methods {
            out.push(Prediction::Second(m));
            if m == ShearMethod::Tophat && self.spec.third_order {
                out.push(Prediction::WithThird);
            }
        }
        out
    }
}

/// An IC-time TTT prediction: a method's second-order spin, or the top-hat one with the
/// third-order term.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Prediction {
    Second(ShearMethod),
    WithThird,
}

impl Prediction {
    /// The name of its rows: the method's, or the top-hat's with `+3rd`.
    pub(super) fn name(self) -> String {
        match self {
            Self::Second(m) => m.name().to_string(),
            Self::WithThird => format!("{}+3rd", ShearMethod::Tophat.name()),
        }
    }
}

/// One comparison: its key, the figures of the paper that show it, and the per-halo values
/// (NaN where undefined).
pub(super) struct Series {
    pub key: RowKey,
    pub figure_amplitude: Option<&'static str>,
    pub figure_angle: Option<&'static str>,
    pub amplitude: Vec<f64>,
    pub angle: Vec<f64>,
    /// Whether this is one of the IC-time TTT/NB rows (the ones subsamples repeat).
    pub at_ic: bool,
    /// Whether its angles are by construction those of another series (a stopping rule's: the
    /// same spin directions as the series grown until the selection snapshot), so that Table 2
    /// and the histograms leave them out.
    pub angle_repeats: bool,
}

fn key(comparison: &str, method: &str, z: f64, z_pair: Option<String>, stopping: &str) -> RowKey {
    RowKey {
        comparison: comparison.into(),
        method: method.into(),
        z,
        z_pair,
        stopping: stopping.into(),
    }
}

/// Ratio and angle of `a` against `b`, per halo, NaN where either is missing.
fn compare(
    n: usize,
    scale: impl Fn(usize) -> f64,
    a: impl Fn(usize) -> Option<[f64; 3]>,
    b: impl Fn(usize) -> Option<[f64; 3]>,
) -> (Vec<f64>, Vec<f64>) {
    (0..n)
        .map(|i| match (a(i), b(i)) {
            (Some(x), Some(y)) => (scale(i) * norm_ratio(&x, &y), angle_deg(&x, &y)),
            _ => (f64::NAN, f64::NAN),
        })
        .unzip()
}

/// Every comparison the snapshots and the spec allow, in the order of the paper's tables.
pub(super) fn series(inp: &Inputs) -> Vec<Series> {
    let n = inp.records.len();
    let (ic, sel) = (inp.roles.ic, inp.roles.select);
    let l_true = |s: usize| move |i: usize| Some(inp.records[i].l_true[s]);
    let mut out = Vec::new();
    let mut push = |key: RowKey,
                    figs: (Option<&'static str>, Option<&'static str>),
                    (amplitude, angle): (Vec<f64>, Vec<f64>),
                    at_ic: bool| {
        let angle_repeats = key.stopping != NO_STOPPING;
        out.push(Series {
            key,
            figure_amplitude: figs.0,
            figure_angle: figs.1,
            amplitude,
            angle,
            at_ic,
            angle_repeats,
        });
    };
    // TTT/NB at the IC time (Figs 1 and 7).
    for m in inp.ic_predictions() {
        push(
            key("TTT/NB", &m.name(), inp.z(ic), None, NO_STOPPING),
            (Some("1"), Some("7")),
            compare(n, |_| 1.0, |i| inp.model(m, i), l_true(ic)),
            true,
        );
    }
    // ZA/NB and TTT/NB at each intermediate snapshot, then at the selection one, grown until
    // the snapshot (the first intermediate is the paper's z = 3: Figs 3 and 8).
    let second_order = &inp.spec.shear_methods;
    for (k, &s) in inp.roles.others.iter().chain([&sel]).enumerate() {
        let g = inp.growth_to(s);
        let figs = if k == 0 && s != sel {
            (Some("3"), Some("8"))
        } else if s == sel && !inp.spec.stopping.is_empty() {
            // Fig. 10's angles at selection are these rows' (see `ANGLE_STOPPING_NOTE`).
            (None, Some("10"))
        } else {
            (None, None)
        };
        push(
            key("ZA/NB", "ZA", inp.z(s), None, NO_STOPPING),
            figs,
            compare(n, |_| g, l_true(ic), l_true(s)),
            false,
        );
        for &m in second_order {
            push(
                key("TTT/NB", m.name(), inp.z(s), None, NO_STOPPING),
                figs,
                compare(n, |_| g, |i| inp.model(Prediction::Second(m), i), l_true(s)),
                false,
            );
        }
    }
    // At selection with each stopping rule (Fig. 6 a–c; angles Fig. 10).
    for rule in &inp.spec.stopping {
        let name = rule.rule.row_name();
        let fig = match rule.rule {
            StoppingRule::Turnaround => "6a",
            StoppingRule::FirstAxis => "6b",
            StoppingRule::Fixed => "6c",
        };
        let results: Vec<&StoppingResult> =
            inp.stopping.iter().filter(|s| s.rule == name).collect();
        for &m in second_order {
            let Some(f) = results
                .iter()
                .find(|s| s.method == m.name())
                .and_then(|s| s.fraction)
            else {
                continue;
            };
            let grow = |i: usize| {
                inp.clock.growth_until(stop_time(
                    f,
                    inp.records[i].stopping_time(rule.rule),
                    inp.t_sel,
                ))
            };
            push(
                key("TTT/NB", m.name(), inp.z(sel), None, name),
                (Some(fig), None),
                compare(
                    n,
                    grow,
                    |i| inp.model(Prediction::Second(m), i),
                    l_true(sel),
                ),
                false,
            );
        }
        // The ZA spin stopped at the first method's stopping time.
        if let Some(f) = results.first().and_then(|s| s.fraction) {
            let grow = |i: usize| {
                inp.clock.growth_until(stop_time(
                    f,
                    inp.records[i].stopping_time(rule.rule),
                    inp.t_sel,
                ))
            };
            push(
                key("ZA/NB", "ZA", inp.z(sel), None, name),
                (Some(fig), None),
                compare(n, grow, l_true(ic), l_true(sel)),
                false,
            );
        }
    }
    // NB/NB: each snapshot against the selection one, and the selection one against the first
    // intermediate (the paper's 0/3, Fig. 4).
    for &s in std::iter::once(&ic).chain(&inp.roles.others) {
        push(
            key(
                "NB/NB",
                "NB",
                inp.z(s),
                Some(format!("{}/{}", inp.z(s), inp.z(sel))),
                NO_STOPPING,
            ),
            (None, None),
            compare(n, |_| 1.0, l_true(s), l_true(sel)),
            false,
        );
    }
    if let Some(&first) = inp.roles.others.first() {
        push(
            key(
                "NB/NB",
                "NB",
                inp.z(sel),
                Some(format!("{}/{}", inp.z(sel), inp.z(first))),
                NO_STOPPING,
            ),
            (Some("4"), None),
            compare(n, |_| 1.0, l_true(sel), l_true(first)),
            false,
        );
    }
    // TTT/TTT at the IC time: methods against each other, and the third-order term alone
    // against the second order (Fig. 2).
    use ShearMethod::{FitExternal, FitTotal, Tophat};
    let has = |m: ShearMethod| second_order.contains(&m);
    let against = |a: ShearMethod, b: ShearMethod| {
        (
            key(
                "TTT/TTT",
                &format!("{}/{}", a.name(), b.name()),
                inp.z(ic),
                None,
                NO_STOPPING,
            ),
            compare(
                n,
                |_| 1.0,
                |i| inp.model(Prediction::Second(a), i),
                |i| inp.model(Prediction::Second(b), i),
            ),
        )
    };
    if has(Tophat) && has(FitTotal) {
        let (k, values) = against(Tophat, FitTotal);
        push(k, (None, None), values, false);
    }
    if has(Tophat) && inp.spec.third_order {
        push(
            key("TTT/TTT", "3rd/2nd", inp.z(ic), None, NO_STOPPING),
            (Some("2"), Some("2")),
            compare(
                n,
                |_| 1.0,
                |i| inp.records[i].l_third,
                |i| inp.model(Prediction::Second(Tophat), i),
            ),
            false,
        );
    }
    if has(FitExternal) && has(FitTotal) {
        let (k, values) = against(FitExternal, FitTotal);
        push(k, (None, None), values, false);
    }
    out
}

/// The summaries of every series; rows without a finite value are left out.
pub(super) fn tables(series: &[Series]) -> Tables {
    let rows = |pick: fn(&Series) -> &[f64], leave_out: fn(&Series) -> bool| -> Vec<Row> {
        series
            .iter()
            .filter(|s| !leave_out(s))
            .filter_map(|s| {
                summarize(pick(s)).map(|summary| Row {
                    key: s.key.clone(),
                    summary,
                })
            })
            .collect()
    };
    let notes = if series.iter().any(|s| s.angle_repeats) {
        vec![ANGLE_STOPPING_NOTE.to_string()]
    } else {
        Vec::new()
    };
    Tables {
        amplitude: rows(|s| &s.amplitude, |_| false),
        angle: rows(|s| &s.angle, |s| s.angle_repeats),
        notes,
    }
}

/// Rows of the IC-time series restricted to the haloes with `mask[i]`.
pub(super) fn ic_rows(
    series: &[Series],
    mask: &[bool],
    methods: &[String],
) -> (Vec<Row>, Vec<Row>) {
    let pick = |v: &[f64]| -> Vec<f64> {
        v.iter()
            .zip(mask)
            .filter(|(_, m)| **m)
            .map(|(x, _)| *x)
            .collect()
    };
    let chosen = series
        .iter()
        .filter(|s| s.at_ic && methods.contains(&s.key.method));
    let mut amplitude = Vec::new();
    let mut angle = Vec::new();
    for s in chosen {
        for (values, rows) in [(&s.amplitude, &mut amplitude), (&s.angle, &mut angle)] {
            if let Some(summary) = summarize(&pick(values)) {
                rows.push(Row {
                    key: s.key.clone(),
                    summary,
                });
            }
        }
    }
    (amplitude, angle)
}
