//! The spin–spin correlations η(r) and η₂(r) (Figs 11, 12) with the Catelan–Porciani model.

use serde_json::Value;

use super::plot::{Axis, Chart, Datum, Mark, Panel, Role, Scale, Series, Style};
use super::{Doc, FigureError, FigureInfo, Sample, Variants, num, short, text};

const R_LABEL: &str = "r [Mpc/h] (comoving separation)";
const ETA_LABEL: &str = "η(r) = ⟨L̂·L̂′⟩";
const ETA2_LABEL: &str = "η₂(r) = ⟨(L̂·L̂′)²⟩ − 1/3";
/// The model drawn: eq. 19 as derived (the document also holds the printed form and Lee–Pen).
const MODEL: &str = "catelan_porciani";

/// Fig. 11 split as in the paper: the IC-time comparison above, the selection-time one below;
/// the time-independent TTT spins at Lagrangian positions belong to both.
const PANELS_11: [&[&str]; 2] = [
    &["true_ic", "ttt_lagrangian"],
    &["true_select", "ttt_lagrangian", "ttt_select"],
];

fn sets<'a>(doc: &Doc<'a>, tag: &str, paper: &str) -> Result<Vec<&'a Value>, FigureError> {
    let correlations = doc.section(
        "correlations",
        " (the job ran without spin–spin correlations)",
    )?;
    let sets: Vec<&Value> = correlations
        .get("sets")
        .and_then(Value::as_array)
        .map(|s| {
            s.iter()
                .filter(|s| text(s, "figure") == Some(tag))
                .collect()
        })
        .unwrap_or_default();
    if sets.is_empty() {
        return Err(doc.missing(format!(
            "correlation set for {paper} (`correlations.sets[].figure` = \"{tag}\")"
        )));
    }
    Ok(sets)
}

fn variant_label(variant: &Value) -> String {
    let positions = text(variant, "positions").unwrap_or("?");
    let name = text(variant, "name").unwrap_or("?");
    match name {
        "ttt_lagrangian" => "TTT spins at Lagrangian positions".into(),
        "ttt_select" => format!("TTT spins at {positions} positions (clustering evolution)"),
        _ => match text(variant, "spins").and_then(|s| s.strip_prefix("true at ")) {
            Some(at) if at == positions => format!("true spins at {at}"),
            Some(at) => format!("true spins at {at}, {positions} positions"),
            None => format!("{name} at {positions} positions"),
        },
    }
}

/// The measured η or η₂ of one variant, with one-sigma bars where the error is known.
fn measured(variant: &Value, squared: bool) -> Vec<Datum> {
    let (key, error) = if squared {
        ("eta2", "eta2_error")
    } else {
        ("eta", "eta_error")
    };
    variant
        .get("bins")
        .and_then(Value::as_array)
        .map(|bins| {
            bins.iter()
                .filter_map(|b| {
                    let y = num(b, key)?;
                    Some(Datum {
                        x: num(b, "r")?,
                        y,
                        bar: num(b, error).map(|e| (y - e, y + e)),
                    })
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The separations the bins span, so every panel shows the whole binning.
fn bin_edges(variant: &Value) -> Vec<f64> {
    variant
        .get("bins")
        .and_then(Value::as_array)
        .map(|bins| {
            bins.iter()
                .flat_map(|b| [num(b, "r_min"), num(b, "r_max")])
                .flatten()
                .collect()
        })
        .unwrap_or_default()
}

/// The model of the analytic spectrum where the job had one (the paper's choice), else the
/// first (measured from the IC).
fn model(set: &Value) -> Option<&Value> {
    let models = set.get("models")?.as_array()?;
    models
        .iter()
        .find(|m| text(m, "source") == Some("analytic"))
        .or_else(|| models.first())
}

/// a² times the model's η₂/a² along its curve, with a fitted to `variant`; `None` without a fit.
fn model_curve(model: &Value, variant: &str) -> Option<Vec<(f64, f64)>> {
    let fit = model
        .get("fits")?
        .as_array()?
        .iter()
        .find(|f| text(f, "variant") == Some(variant) && text(f, "model") == Some(MODEL))?;
    let a = num(fit.get("amplitude")?, "a")?;
    let curve = model.get("curve")?.as_array()?;
    Some(
        curve
            .iter()
            .filter_map(|p| Some((num(p, "r")?, a * a * num(p, MODEL)?)))
            .collect(),
    )
}

/// The series of the variants `names` (all the set's, when `None`) of one set of one document.
fn set_series(
    doc: &Doc<'_>,
    set: &Value,
    names: Option<&[&str]>,
    squared: bool,
    variants: &mut Variants,
    edges: &mut Vec<f64>,
) -> Vec<Series> {
    let mut out = Vec::new();
    let all = set
        .get("variants")
        .and_then(Value::as_array)
        .map(Vec::as_slice)
        .unwrap_or_default();
    let chosen: Vec<&Value> = match names {
        Some(names) => names
            .iter()
            .filter_map(|n| all.iter().find(|v| text(v, "name") == Some(n)))
            .collect(),
        None => all.iter().collect(),
    };
    let model = if squared { model(set) } else { None };
    for variant in chosen {
        let name = text(variant, "name").unwrap_or("?");
        let v = variants.index(name, || variant_label(variant));
        let style = Style::of(doc.index, v, doc.count);
        edges.extend(bin_edges(variant));
        if let Some(curve) = model.and_then(|m| model_curve(m, name)) {
            out.push(Series {
                role: Role::Model,
                document: doc.label.to_string(),
                variant: name.to_string(),
                style: Style {
                    width: 1.2,
                    ..style
                },
                mark: Mark::Line(curve),
            });
        }
        out.push(Series {
            role: Role::Data,
            document: doc.label.to_string(),
            variant: name.to_string(),
            style: Style {
                width: 1.0,
                dash: None,
                ..style
            },
            mark: Mark::Points(measured(variant, squared)),
        });
    }
    out
}

fn panel(title: String, series: Vec<Series>, edges: &[f64], squared: bool) -> Panel {
    let x = Axis::fit(R_LABEL, Scale::Log, edges.iter().copied(), &[], (0.1, 10.0));
    // Only the data and model curves inside the shown separations set the y range.
    let ys = super::extent(&series)
        .into_iter()
        .filter(|&(r, _)| r >= x.min && r <= x.max)
        .map(|p| p.1);
    let y = Axis::fit(
        if squared { ETA2_LABEL } else { ETA_LABEL },
        Scale::Linear,
        ys,
        &[0.0],
        (-0.1, 0.1),
    );
    Panel {
        title,
        x,
        y,
        series,
        guides: vec![0.0],
    }
}

fn notes(doc: &Doc<'_>, squared: bool) -> Vec<String> {
    let correlations = &doc.root["correlations"];
    let mut notes = Vec::new();
    if let Some(method) = correlations.get("errors").and_then(|e| text(e, "method")) {
        notes.push(format!("Bars: one sigma ({method}); none where unknown."));
    }
    if squared {
        let radius = num(correlations, "fit_radius").map_or_else(String::new, |r| {
            format!(", a fitted at r ≈ {} Mpc/h", short(r))
        });
        notes.push(format!("Lines: Catelan–Porciani η₂ (eq. 19){radius},"));
        notes.push("one per variant, in its pattern.".into());
    }
    notes
}

fn finish(
    info: &FigureInfo,
    docs: &[Doc<'_>],
    variants: &Variants,
    panels: Vec<Panel>,
    squared: bool,
) -> Chart {
    let legend = super::legend(
        docs,
        variants,
        Sample {
            line: squared,
            marker: true,
        },
        Vec::new(),
    );
    super::chart(info, panels, legend, notes(&docs[0], squared))
}

/// Fig. 11: η(r) (`squared` false) or η₂(r) of the main selection.
pub(super) fn eta(
    info: &FigureInfo,
    docs: &[Doc<'_>],
    squared: bool,
) -> Result<Chart, FigureError> {
    let mut variants = Variants::default();
    let mut panels: Vec<(Vec<Series>, Vec<f64>)> = vec![Default::default(), Default::default()];
    let mut titles = [String::new(), String::new()];
    for doc in docs {
        let set = sets(doc, "11", "Fig. 11")?[0];
        for (i, names) in PANELS_11.iter().enumerate() {
            let (series, edges) = &mut panels[i];
            series.extend(set_series(
                doc,
                set,
                Some(names),
                squared,
                &mut variants,
                edges,
            ));
        }
        if titles[0].is_empty() {
            let positions = |name: &str| {
                set.get("variants")
                    .and_then(Value::as_array)
                    .and_then(|v| v.iter().find(|v| text(v, "name") == Some(name)))
                    .and_then(|v| text(v, "positions"))
                    .unwrap_or("?")
                    .to_string()
            };
            let selection = text(set, "selection").unwrap_or("?");
            titles[0] = format!(
                "Haloes selected at {selection}: spins at the IC time ({})",
                positions("true_ic")
            );
            titles[1] = format!(
                "Haloes selected at {selection}: spins at selection ({})",
                positions("true_select")
            );
        }
    }
    let panels = panels
        .into_iter()
        .zip(titles)
        .map(|((series, edges), title)| panel(title, series, &edges, squared))
        .collect();
    Ok(finish(info, docs, &variants, panels, squared))
}

/// Fig. 12: η₂(r) of each further selection, one panel per selection.
pub(super) fn selections(info: &FigureInfo, docs: &[Doc<'_>]) -> Result<Chart, FigureError> {
    let mut variants = Variants::default();
    // (selection key, title, series, edges), in order of first appearance.
    let mut panels: Vec<(String, String, Vec<Series>, Vec<f64>)> = Vec::new();
    for doc in docs {
        for set in sets(doc, "12", "Fig. 12")? {
            let selection = text(set, "selection").unwrap_or("?");
            let min = num(set, "min_particles").map_or_else(|| "?".into(), short);
            let max = num(set, "max_particles").map(short);
            let key = format!("{selection}|{min}|{}", max.as_deref().unwrap_or(""));
            let i = if let Some(i) = panels.iter().position(|p| p.0 == key) {
                i
            } else {
                let range = match &max {
                    Some(max) => format!("{min} to {max} particles"),
                    None => format!("at least {min} particles"),
                };
                let haloes = if docs.len() == 1 {
                    num(set, "haloes")
                        .map_or_else(String::new, |h| format!(", {} haloes", short(h)))
                } else {
                    String::new()
                };
                panels.push((
                    key,
                    format!("Haloes selected at {selection} with {range}{haloes}"),
                    Vec::new(),
                    Vec::new(),
                ));
                panels.len() - 1
            };
            let (_, _, series, edges) = &mut panels[i];
            series.extend(set_series(doc, set, None, true, &mut variants, edges));
        }
    }
    let panels = panels
        .into_iter()
        .map(|(_, title, series, edges)| panel(title, series, &edges, true))
        .collect();
    Ok(finish(info, docs, &variants, panels, true))
}
