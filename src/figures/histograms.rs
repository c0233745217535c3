//! The amplitude-ratio and angle histograms (Figs 1–4, 6–8, 10), found in the document by the
//! paper figure each histogram is tagged with.

use serde_json::Value;
use ttt_core::analysis::spec::ShearMethod;

use super::plot::{Axis, LegendEntry, Mark, Panel, Role, Scale, Series, Stands, Style};
use super::{Doc, FigureError, FigureInfo, Sample, Variants, num, short, text};

/// Points of the smooth random-orientation curve across 0–180°.
const RANDOM_POINTS: usize = 181;

/// One histogram of the document, read and checked.
struct Histogram<'a> {
    raw: &'a Value,
    table: &'a str,
    comparison: &'a str,
    method: &'a str,
    edges: Vec<f64>,
    /// Fraction of the haloes in each bin (those beyond the edges included in the total).
    fractions: Vec<f64>,
}

/// `figure` tags `tag` or one of its panels (`6` → `6a`, `6b`; never `1` → `10`).
fn tagged(figure: &str, tag: &str) -> bool {
    figure
        .strip_prefix(tag)
        .is_some_and(|rest| rest.is_empty() || rest.chars().all(|c| c.is_ascii_lowercase()))
}

fn read<'a>(doc: &Doc<'_>, raw: &'a Value, at: usize) -> Result<Histogram<'a>, FigureError> {
    let bad = |what: &str| doc.missing(format!("valid `histograms[{at}]` ({what})"));
    let numbers = |key: &str| -> Option<Vec<f64>> {
        raw.get(key)?
            .as_array()?
            .iter()
            .map(Value::as_f64)
            .collect()
    };
    let edges = numbers("edges").ok_or_else(|| bad("edges"))?;
    let counts = numbers("counts").ok_or_else(|| bad("counts"))?;
    if edges.len() != counts.len() + 1 || counts.is_empty() {
        return Err(bad("one more edge than counts"));
    }
    let total = counts.iter().sum::<f64>()
        + num(raw, "below").unwrap_or(0.0)
        + num(raw, "above").unwrap_or(0.0);
    let fractions = counts
        .iter()
        .map(|&c| if total > 0.0 { c / total } else { 0.0 })
        .collect();
    Ok(Histogram {
        raw,
        table: text(raw, "table").ok_or_else(|| bad("table"))?,
        comparison: text(raw, "comparison").unwrap_or("?"),
        method: text(raw, "method").unwrap_or("?"),
        edges,
        fractions,
    })
}

/// A panel groups the histograms of one table, figure panel and stopping rule.
fn panel_key(h: &Histogram<'_>) -> String {
    format!(
        "{}|{}|{}",
        text(h.raw, "figure").unwrap_or(""),
        h.table,
        text(h.raw, "stopping").unwrap_or("")
    )
}

/// The legend of a histogram; a method's rows are told by parsing their name into
/// [`ShearMethod`], so no method's name is spelled here.
fn variant_label(comparison: &str, method: &str) -> String {
    let tophat = ShearMethod::Tophat.name();
    let shear = match serde_json::from_value::<ShearMethod>(Value::from(method)) {
        Ok(ShearMethod::Tophat) => Some("top-hat shear"),
        Ok(ShearMethod::FitTotal) => Some("fitted total shear"),
        Ok(ShearMethod::FitExternal) => Some("fitted external shear"),
        Err(_) => None,
    };
    if comparison == "TTT/NB" {
        if let Some(shear) = shear {
            return format!("TTT, {shear}");
        }
        if method.strip_suffix("+3rd") == Some(tophat) {
            return "TTT + third order, top-hat shear".into();
        }
    }
    match (comparison, method) {
        ("ZA/NB", _) => "Zel'dovich velocities".into(),
        ("NB/NB", _) => "N-body".into(),
        ("TTT/TTT", "3rd/2nd") => "third- versus second-order TTT".into(),
        _ => format!("{comparison} {method}"),
    }
}

/// The ratio on a panel's x axis.
fn amplitude_label(first: &Histogram<'_>) -> String {
    match (first.comparison, text(first.raw, "z_pair")) {
        ("TTT/TTT", _) if first.method == "3rd/2nd" => "|L⁽³⁾| / |L⁽²⁾|".into(),
        ("NB/NB", Some(pair)) => match pair.split_once('/') {
            Some((a, b)) => format!("L_true(z = {a}) / L_true(z = {b})"),
            None => "L_true ratio".into(),
        },
        _ => "L_model / L_true".into(),
    }
}

/// The panel's title: the quantity, the epoch and the stopping rule.
fn panel_title(doc: &Doc<'_>, first: &Histogram<'_>) -> String {
    let quantity = if first.table == "angle" {
        "Angle between spins"
    } else {
        "Spin amplitude ratio"
    };
    let epoch = match (text(first.raw, "z_pair"), num(first.raw, "z")) {
        (Some(pair), _) => pair
            .split_once('/')
            .map_or_else(|| pair.to_string(), |(a, b)| format!("z = {a} to z = {b}")),
        (None, Some(z)) => format!("z = {}", short(z)),
        (None, None) => String::new(),
    };
    // Growth is involved only in the TTT and ZA spins of snapshots after the ICs.
    let ic_z = doc
        .root
        .get("snapshots")
        .and_then(Value::as_array)
        .and_then(|s| s.iter().find(|s| text(s, "role") == Some("ic")))
        .and_then(|s| num(s, "z"));
    let grows = matches!(first.comparison, "TTT/NB" | "ZA/NB")
        && text(first.raw, "z_pair").is_none()
        && num(first.raw, "z") != ic_z;
    let stopping = match text(first.raw, "stopping") {
        // Format 1 documents wrote null where growth is not involved.
        None => String::new(),
        Some("none") if !grows => String::new(),
        Some("none") if text(first.raw, "figure") == Some("10") => {
            ", the same for every stopping rule".into()
        }
        Some("none") => ", linear growth not stopped".into(),
        Some(rule) => {
            let fraction = (doc.count == 1)
                .then(|| doc.root.get("stopping")?.as_array())
                .flatten()
                .and_then(|rules| {
                    rules.iter().find(|r| {
                        text(r, "rule") == Some(rule)
                            && text(r, "method") == Some(ShearMethod::Tophat.name())
                    })
                })
                .and_then(|r| num(r, "fraction"));
            match fraction {
                Some(f) => format!(", t_TTT = {} {rule} (top-hat)", short(f)),
                None => format!(", t_TTT a fraction of {rule}"),
            }
        }
    };
    format!("{quantity} at {epoch}{stopping}")
}

/// The expected fraction of haloes per bin for random orientations: the solid angle between
/// θ₁ and θ₂ over 4π, (cos θ₁ − cos θ₂)/2, i.e. a density ∝ sin θ (flat in cos θ).
pub(super) fn random_fraction(theta_lo_deg: f64, theta_hi_deg: f64) -> f64 {
    (theta_lo_deg.to_radians().cos() - theta_hi_deg.to_radians().cos()) / 2.0
}

/// The random-orientation curve on a panel of bins `edges`: smooth, sin θ · Δθ/2 per bin of
/// width Δθ, when the bins are equal; else the exact fraction in each bin as a step.
fn random_curve(edges: &[f64]) -> Mark {
    let width = edges[1] - edges[0];
    let equal = edges
        .windows(2)
        .all(|w| ((w[1] - w[0]) - width).abs() <= 1e-9 * width.abs());
    if equal {
        Mark::Line(
            (0..RANDOM_POINTS)
                .map(|i| {
                    let theta = 180.0 * i as f64 / (RANDOM_POINTS - 1) as f64;
                    (theta, theta.to_radians().sin() * width.to_radians() / 2.0)
                })
                .collect(),
        )
    } else {
        Mark::Step {
            edges: edges.to_vec(),
            heights: edges
                .windows(2)
                .map(|w| random_fraction(w[0], w[1]))
                .collect(),
        }
    }
}

/// The figure of the histograms tagged `tag`.
pub(super) fn chart(
    info: &FigureInfo,
    tag: &str,
    docs: &[Doc<'_>],
) -> Result<super::plot::Chart, FigureError> {
    let mut variants = Variants::default();
    // Panels in order of first appearance: (key, title, series, histograms' edges).
    let mut panels: Vec<(String, String, &str, String, Vec<Series>)> = Vec::new();
    for doc in docs {
        let all = doc
            .section("histograms", "")?
            .as_array()
            .ok_or_else(|| doc.missing("`histograms` list"))?;
        let mut found = false;
        for (at, raw) in all.iter().enumerate() {
            if !text(raw, "figure").is_some_and(|f| tagged(f, tag)) {
                continue;
            }
            found = true;
            let h = read(doc, raw, at)?;
            let key = panel_key(&h);
            let i = match panels.iter().position(|p| p.0 == key) {
                Some(i) => i,
                None => {
                    let x_label = if h.table == "angle" {
                        "θ [degrees]".to_string()
                    } else {
                        amplitude_label(&h)
                    };
                    panels.push((key, panel_title(doc, &h), h.table, x_label, Vec::new()));
                    panels.len() - 1
                }
            };
            let variant_key = format!("{} {}", h.comparison, h.method);
            let v = variants.index(&variant_key, || variant_label(h.comparison, h.method));
            panels[i].4.push(Series {
                role: Role::Data,
                document: doc.label.to_string(),
                variant: variant_key,
                style: Style::of(doc.index, v, docs.len()),
                mark: Mark::Step {
                    edges: h.edges,
                    heights: h.fractions,
                },
            });
        }
        if !found {
            return Err(doc.missing(format!(
                "histograms for {} (`histograms[].figure` = \"{tag}\")",
                info.paper
            )));
        }
    }
    // Amplitude bins extend over six decades; every panel shows the decades that hold haloes
    // in any panel, at least 0.1 to 10, and the clip hides the empty rest.
    let occupied: Vec<f64> = panels
        .iter()
        .filter(|p| p.2 != "angle")
        .flat_map(|p| &p.4)
        .flat_map(|s| match &s.mark {
            Mark::Step { edges, heights } => heights
                .iter()
                .enumerate()
                .filter(|(_, h)| **h > 0.0)
                .flat_map(|(i, _)| [edges[i], edges[i + 1]])
                .collect::<Vec<_>>(),
            _ => Vec::new(),
        })
        .collect();
    // As in the paper's Fig. 2, the angle panel above the amplitude panel of the same epoch.
    if tag == "2" {
        panels.sort_by_key(|p| p.2 != "angle");
    }
    let mut any_angle = false;
    let panels = panels
        .into_iter()
        .map(|(_, title, table, x_label, mut series)| {
            let angle = table == "angle";
            let x = if angle {
                Axis::fixed(x_label, Scale::Linear, 0.0, 180.0)
            } else {
                Axis::fit(
                    x_label,
                    Scale::Log,
                    occupied.iter().copied(),
                    &[0.1, 10.0],
                    (0.1, 10.0),
                )
            };
            if angle {
                any_angle = true;
                if let Some(Mark::Step { edges, .. }) = series.first().map(|s| &s.mark) {
                    let curve = random_curve(edges);
                    series.push(Series {
                        role: Role::Reference,
                        document: String::new(),
                        variant: "random".into(),
                        style: Style::reference("#000000", Some("6 4")),
                        mark: curve,
                    });
                }
            }
            let y = Axis::fit(
                "fraction of haloes per bin",
                Scale::Linear,
                super::extent(&series).into_iter().map(|p| p.1),
                &[0.0],
                (0.0, 1.0),
            );
            Panel {
                title,
                x,
                y,
                series,
                guides: Vec::new(),
            }
        })
        .collect();
    let references = if any_angle {
        vec![LegendEntry {
            label: "random orientations (∝ sin θ)".into(),
            stands: Stands::Reference {
                document: String::new(),
                variant: "random".into(),
            },
            style: Style::reference("#000000", Some("6 4")),
            line: true,
            marker: false,
        }]
    } else {
        Vec::new()
    };
    let legend = super::legend(
        docs,
        &variants,
        Sample {
            line: true,
            marker: false,
        },
        references,
    );
    Ok(super::chart(info, panels, legend, Vec::new()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_match_their_panels_but_not_longer_numbers() {
        assert!(tagged("6", "6"));
        assert!(tagged("6b", "6"));
        assert!(!tagged("10", "1"));
        assert!(!tagged("11", "1"));
        assert!(tagged("10", "10"));
    }

    #[test]
    fn random_orientations_fill_the_sphere_once_and_half_of_it_below_90_degrees() {
        assert!((random_fraction(0.0, 180.0) - 1.0).abs() < 1e-15);
        assert!((random_fraction(0.0, 90.0) - 0.5).abs() < 1e-15);
        // Flat in cos θ: equal steps of cos θ hold equal fractions.
        let (a, b) = (60f64, 90f64);
        assert!((random_fraction(a, b) - random_fraction(0.0, a)).abs() < 1e-12);
    }

    #[test]
    fn the_smooth_random_curve_integrates_to_one_over_the_bin_width() {
        let edges: Vec<f64> = (0..=36).map(|i| 5.0 * f64::from(i)).collect();
        let Mark::Line(points) = random_curve(&edges) else {
            panic!("equal bins give a smooth curve");
        };
        let area: f64 = points
            .windows(2)
            .map(|w| (w[1].0 - w[0].0) * (w[0].1 + w[1].1) / 2.0)
            .sum();
        assert!((area / 5.0 - 1.0).abs() < 1e-4, "{area}");
    }
}
