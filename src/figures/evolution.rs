//! The evolution of the true spin amplitude (Fig. 5) and direction (Fig. 9) over the snapshots.

use serde_json::Value;

use super::plot::{
    Axis, Chart, Datum, LegendEntry, Mark, Panel, Role, Scale, Series, Stands, Style,
};
use super::{Doc, FigureError, FigureInfo, Sample, Variants, num, short, text};

/// Points of each drawn curve across 0 ≤ t/t_sel ≤ 1.
const CURVE_POINTS: usize = 201;

/// The paper's stopping epoch for Fig. 5, maximum expansion, when the job has no common-epoch
/// (`t0`) rule to take it from.
const PAPER_STOP: f64 = 0.5;

const X_LABEL: &str = "t / t_sel (cosmic time over that of the selection snapshot)";

fn points<'a>(doc: &Doc<'a>) -> Result<&'a [Value], FigureError> {
    let evolution = doc.section(
        "evolution",
        " (it needs the snapshots between IC and selection)",
    )?;
    evolution
        .get("points")
        .and_then(Value::as_array)
        .filter(|p| !p.is_empty())
        .map(Vec::as_slice)
        .ok_or_else(|| doc.missing("`evolution.points`"))
}

/// Mean and 68.3 % interval of `key` at every snapshot, against t/t_sel.
fn statistic(points: &[Value], key: &str) -> Vec<Datum> {
    points
        .iter()
        .filter_map(|p| {
            let stat = p.get(key)?;
            let bar = num(stat, "p15_9").zip(num(stat, "p84_1"));
            Some(Datum {
                x: num(p, "t_over_t_select")?,
                y: num(stat, "mean")?,
                bar,
            })
        })
        .collect()
}

/// The mean at the selection time (the latest point).
fn mean_at_selection(data: &[Datum]) -> Option<f64> {
    data.iter().max_by(|a, b| a.x.total_cmp(&b.x)).map(|d| d.y)
}

fn mean_series(doc: &Doc<'_>, data: Vec<Datum>, docs: usize) -> Series {
    Series {
        role: Role::Data,
        document: doc.label.to_string(),
        variant: "mean".into(),
        style: Style {
            dash: None,
            width: 1.0,
            ..Style::of(doc.index, 0, docs)
        },
        mark: Mark::Points(data),
    }
}

fn reference(doc: &Doc<'_>, variant: &str, dash: Option<&'static str>, mark: Mark) -> Series {
    Series {
        role: Role::Reference,
        document: doc.label.to_string(),
        variant: variant.into(),
        style: Style::reference(Style::document_colour(doc.index, doc.count), dash),
        mark,
    }
}

/// The linear TTT growth a²Ḋ relative to the IC time, through the document's values at the
/// snapshots: a power law between two of them (exact in Einstein–de Sitter, where it is ∝ t) and
/// ∝ t before the first (matter domination).
struct Growth(Vec<(f64, f64)>);

impl Growth {
    fn new(points: &[Value]) -> Option<Self> {
        let mut table: Vec<(f64, f64)> = points
            .iter()
            .filter_map(|p| Some((num(p, "t_over_t_select")?, num(p, "linear_growth_from_ic")?)))
            .filter(|&(t, g)| t > 0.0 && g > 0.0)
            .collect();
        table.sort_by(|a, b| a.0.total_cmp(&b.0));
        table.dedup_by(|a, b| a.0 == b.0);
        (!table.is_empty()).then_some(Self(table))
    }

    fn at(&self, t: f64) -> f64 {
        let table = &self.0;
        let (t0, g0) = table[0];
        if t <= t0 || table.len() == 1 {
            return g0 * t / t0;
        }
        let i = table
            .partition_point(|&(tt, _)| tt < t)
            .min(table.len() - 1);
        let ((ta, ga), (tb, gb)) = (table[i - 1], table[i]);
        let slope = (gb / ga).ln() / (tb / ta).ln();
        ga * (t / ta).powf(slope)
    }
}

/// The common stopping epoch over t_sel: the job's calibrated `t0` rule for the top-hat shear,
/// else the paper's maximum expansion; and a description for the legend.
fn stopping_epoch(doc: &Doc<'_>) -> (f64, String) {
    let t_sel_over_t0 = doc
        .root
        .get("snapshots")
        .and_then(Value::as_array)
        .and_then(|s| s.iter().find(|s| text(s, "role") == Some("select")))
        .and_then(|s| num(s, "t_over_t0"))
        .filter(|&t| t > 0.0)
        .unwrap_or(1.0);
    let rule = doc
        .root
        .get("stopping")
        .and_then(Value::as_array)
        .and_then(|rules| {
            rules
                .iter()
                .find(|r| text(r, "rule") == Some("t0") && text(r, "method") == Some("tophat"))
        })
        .and_then(|r| num(r, "fraction"));
    match rule {
        Some(f) => (
            f / t_sel_over_t0,
            format!("linear TTT stopped at {} t0 (top-hat)", short(f)),
        ),
        None => (
            PAPER_STOP / t_sel_over_t0,
            "linear TTT stopped at maximum expansion, 0.5 t0".into(),
        ),
    }
}

fn curve(t_start: f64, f: impl Fn(f64) -> f64) -> Mark {
    Mark::Line(
        (0..CURVE_POINTS)
            .map(|i| {
                let t = t_start + (1.0 - t_start) * i as f64 / (CURVE_POINTS - 1) as f64;
                (t, f(t))
            })
            .collect(),
    )
}

fn panel(title: &str, y: Axis, series: Vec<Series>) -> Panel {
    Panel {
        title: title.into(),
        // A margin either side, so the markers at the IC time and at selection are not cut.
        x: Axis::fixed(X_LABEL, Scale::Linear, -0.02, 1.02),
        y,
        series,
        guides: Vec::new(),
    }
}

fn mean_legend(docs: &[Doc<'_>], references: Vec<LegendEntry>) -> Vec<LegendEntry> {
    let mut variants = Variants::default();
    variants.index("mean", || "mean, bars: 68.3 % interval".into());
    super::legend(
        docs,
        &variants,
        Sample {
            line: false,
            marker: true,
        },
        references,
    )
}

/// What the legend entry of `doc`'s reference curve `variant` stands for.
fn stands_for(doc: &Doc<'_>, variant: &str) -> Stands {
    Stands::Reference {
        document: doc.label.to_string(),
        variant: variant.into(),
    }
}

/// The legend entry of a reference curve of `doc`.
fn legend_line(
    doc: &Doc<'_>,
    text: &str,
    dash: Option<&'static str>,
    stands: Stands,
) -> LegendEntry {
    LegendEntry {
        label: doc.prefixed(text),
        stands,
        style: Style::reference(Style::document_colour(doc.index, doc.count), dash),
        line: true,
        marker: false,
    }
}

/// Fig. 5: L(t)/L(t_sel) and L(t)/L(t_ic) with linear TTT growth stopped at a common epoch.
pub(super) fn amplitude(info: &FigureInfo, docs: &[Doc<'_>]) -> Result<Chart, FigureError> {
    let (mut top, mut bottom, mut references) = (Vec::new(), Vec::new(), Vec::new());
    for doc in docs {
        let points = points(doc)?;
        let (to_select, to_ic) = (
            statistic(points, "ratio_to_select"),
            statistic(points, "ratio_to_ic"),
        );
        if to_select.is_empty() || to_ic.is_empty() {
            return Err(doc.missing("`evolution.points[].ratio_to_select` and `ratio_to_ic`"));
        }
        for (data, out) in [(&to_select, &mut top), (&to_ic, &mut bottom)] {
            if let Some(m) = mean_at_selection(data) {
                out.push(reference(
                    doc,
                    "mean-at-selection",
                    Some("1 3"),
                    Mark::Line(vec![(0.0, m), (1.0, m)]),
                ));
            }
        }
        references.push(legend_line(
            doc,
            "mean at t_sel",
            Some("1 3"),
            stands_for(doc, "mean-at-selection"),
        ));
        if let Some(growth) = Growth::new(points) {
            let (stop, description) = stopping_epoch(doc);
            let t_start = growth.0[0].0;
            let g = move |t: f64| growth.at(t.min(stop));
            let g_sel = g(1.0);
            top.push(reference(
                doc,
                "linear-ttt",
                None,
                curve(t_start, |t| g(t) / g_sel),
            ));
            bottom.push(reference(doc, "linear-ttt", None, curve(t_start, g)));
            references.push(legend_line(
                doc,
                &description,
                None,
                stands_for(doc, "linear-ttt"),
            ));
        }
        top.push(mean_series(doc, to_select, docs.len()));
        bottom.push(mean_series(doc, to_ic, docs.len()));
    }
    let log_axis = |label: &str, series: &[Series]| {
        Axis::fit(
            label,
            Scale::Log,
            super::extent(series).into_iter().map(|p| p.1),
            &[1.0],
            (0.01, 1.0),
        )
    };
    let panels = vec![
        panel(
            "Relative to the spin at selection",
            log_axis("L(t) / L(t_sel)", &top),
            top,
        ),
        panel(
            "Relative to the spin at the IC time",
            log_axis("L(t) / L(t_ic)", &bottom),
            bottom,
        ),
    ];
    Ok(super::chart(
        info,
        panels,
        mean_legend(docs, references),
        Vec::new(),
    ))
}

/// Fig. 9: the angle between L(t) and L(t_sel), and between L(t) and L(t_ic), with the fits
/// A (1 − t/t_sel)^α and A (t/t_sel)^β.
pub(super) fn direction(info: &FigureInfo, docs: &[Doc<'_>]) -> Result<Chart, FigureError> {
    let (mut top, mut bottom, mut references) = (Vec::new(), Vec::new(), Vec::new());
    for doc in docs {
        let points = points(doc)?;
        let (to_select, to_ic) = (
            statistic(points, "angle_to_select_deg"),
            statistic(points, "angle_to_ic_deg"),
        );
        if to_select.is_empty() || to_ic.is_empty() {
            return Err(
                doc.missing("`evolution.points[].angle_to_select_deg` and `angle_to_ic_deg`")
            );
        }
        let evolution = &doc.root["evolution"];
        let fit = |key: &str| {
            let f = evolution.get(key)?;
            Some((num(f, "amplitude")?, num(f, "exponent")?))
        };
        if let Some((a, alpha)) = fit("angle_to_select_fit") {
            top.push(reference(
                doc,
                "fit",
                Some("6 4"),
                curve(0.0, |t| a * (1.0 - t).powf(alpha)),
            ));
            references.push(legend_line(
                doc,
                &format!("fit {}° (1 − t/t_sel)^{}", short(a), short(alpha)),
                Some("6 4"),
                // Each fit is drawn in one panel only, both under the variant `fit`.
                Stands::Panel(0),
            ));
        }
        if let Some((a, beta)) = fit("angle_to_ic_fit") {
            bottom.push(reference(
                doc,
                "fit",
                Some("6 4"),
                curve(0.0, |t| a * t.powf(beta)),
            ));
            references.push(legend_line(
                doc,
                &format!("fit {}° (t/t_sel)^{}", short(a), short(beta)),
                Some("6 4"),
                Stands::Panel(1),
            ));
        }
        top.push(mean_series(doc, to_select, docs.len()));
        bottom.push(mean_series(doc, to_ic, docs.len()));
    }
    let degrees = |label: &str, series: &[Series]| {
        Axis::fit(
            label,
            Scale::Linear,
            super::extent(series).into_iter().map(|p| p.1),
            &[0.0],
            (0.0, 90.0),
        )
    };
    let panels = vec![
        panel(
            "Angle to the spin at selection",
            degrees("θ(L(t), L(t_sel)) [degrees]", &top),
            top,
        ),
        panel(
            "Angle to the spin at the IC time",
            degrees("θ(L(t), L(t_ic)) [degrees]", &bottom),
            bottom,
        ),
    ];
    Ok(super::chart(
        info,
        panels,
        mean_legend(docs, references),
        vec!["Linear TTT predicts perfect alignment (0°).".into()],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growth_between_snapshots_is_exact_for_a_power_law() {
        // Einstein–de Sitter: a²Ḋ ∝ t.
        let points: Vec<Value> = [0.01, 0.2, 0.5, 1.0]
            .iter()
            .map(|&t| serde_json::json!({"t_over_t_select": t, "linear_growth_from_ic": t / 0.01}))
            .collect();
        let growth = Growth::new(&points).unwrap();
        for t in [0.005, 0.05, 0.3, 0.77, 1.0] {
            assert!((growth.at(t) - t / 0.01).abs() < 1e-9 * t / 0.01, "{t}");
        }
    }
}
