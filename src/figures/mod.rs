//! The paper's figures drawn as standalone SVG documents from one or more result documents.
//!
//! Pure: it reads `serde_json::Value`s (the result document as stored or served, so a document
//! written by an older build still draws as far as its data go) and returns text. Several
//! documents overlay the same figure on the same axes, each job in its own colour, so that two
//! stopping rules or two simulations can be compared at a glance. What a figure needs and a
//! document lacks is reported as [`FigureError::Missing`] naming the section, never a panic.
//!
//! The SVG carries, for each panel, its axis transform as `data-` attributes and, for each
//! series, the document and variant it draws (`<g class="series" data-document=… data-variant=…>`),
//! so the drawing can be checked against the document it came from.

mod correlations;
mod evolution;
mod histograms;
mod plot;

pub use plot::escape;

use serde_json::Value;

use plot::{Chart, LegendEntry, Series, Stands, Style};

/// One figure the module can draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FigureInfo {
    /// The name in `GET /v1/jobs/{id}/figures/{name}.svg`.
    pub name: &'static str,
    /// What it shows.
    pub title: &'static str,
    /// The paper's figure it reproduces, e.g. "Fig. 11".
    pub paper: &'static str,
}

/// Every figure, in the paper's order.
pub const FIGURES: &[FigureInfo] = &[
    FigureInfo {
        name: "amplitude-initial",
        title: "Predicted versus true spin amplitude at the initial time, by shear method",
        paper: "Fig. 1",
    },
    FigureInfo {
        name: "third-order",
        title: "Third- versus second-order TTT spin: angle and amplitude ratio",
        paper: "Fig. 2",
    },
    FigureInfo {
        name: "amplitude-quasilinear",
        title: "Model versus true spin amplitude in the quasi-linear regime",
        paper: "Fig. 3",
    },
    FigureInfo {
        name: "amplitude-growth",
        title: "True growth of the spin amplitude towards the selection time",
        paper: "Fig. 4",
    },
    FigureInfo {
        name: "evolution-amplitude",
        title: "Evolution of the true spin amplitude against linear TTT growth",
        paper: "Fig. 5",
    },
    FigureInfo {
        name: "amplitude-final",
        title: "Model versus true spin amplitude at selection, by stopping rule",
        paper: "Fig. 6",
    },
    FigureInfo {
        name: "angle-initial",
        title: "Angle between model and true spins at the initial time, by shear method",
        paper: "Fig. 7",
    },
    FigureInfo {
        name: "angle-quasilinear",
        title: "Angle between model and true spins in the quasi-linear regime",
        paper: "Fig. 8",
    },
    FigureInfo {
        name: "evolution-direction",
        title: "Evolution of the true spin direction with the empirical fits",
        paper: "Fig. 9",
    },
    FigureInfo {
        name: "angle-final",
        title: "Angle between model and true spins at selection (the same for every stopping rule)",
        paper: "Fig. 10",
    },
    FigureInfo {
        name: "eta",
        title: "Spin–spin correlation η(r) of true and TTT spins",
        paper: "Fig. 11 (left)",
    },
    FigureInfo {
        name: "eta2",
        title: "Spin–spin correlation η₂(r) with the fitted Catelan–Porciani model",
        paper: "Fig. 11 (right)",
    },
    FigureInfo {
        name: "eta2-selections",
        title: "η₂(r) of the further halo selections with the fitted Catelan–Porciani model",
        paper: "Fig. 12",
    },
];

/// Why a figure cannot be drawn.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FigureError {
    /// The name is not in [`FIGURES`].
    #[error("unknown figure `{name}`; the figures are: {known}")]
    Unknown {
        /// The name asked for.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// No document was given.
    #[error("figure `{0}` needs at least one result document")]
    NoDocuments(String),
    /// A document lacks what the figure draws.
    #[error("figure `{figure}`: document `{document}` has no {missing}")]
    Missing {
        /// The figure asked for.
        figure: String,
        /// The document's legend label.
        document: String,
        /// What is missing, naming the document's section.
        missing: String,
    },
}

/// The figure `name` as a complete SVG document, drawn from `documents`, each a legend label
/// (e.g. "job 3") and its result document.
///
/// # Errors
/// [`FigureError::Unknown`] for a name not in [`FIGURES`], [`FigureError::NoDocuments`] for an
/// empty slice, [`FigureError::Missing`] when a document lacks the figure's data.
pub fn render(name: &str, documents: &[(&str, &Value)]) -> Result<String, FigureError> {
    let info = FIGURES
        .iter()
        .find(|f| f.name == name)
        .ok_or_else(|| unknown(name))?;
    if documents.is_empty() {
        return Err(FigureError::NoDocuments(name.to_string()));
    }
    let docs: Vec<Doc<'_>> = documents
        .iter()
        .enumerate()
        .map(|(index, &(label, root))| Doc {
            figure: info.name,
            index,
            count: documents.len(),
            label,
            root,
        })
        .collect();
    let chart = match info.name {
        "amplitude-initial" => histograms::chart(info, "1", &docs),
        "third-order" => histograms::chart(info, "2", &docs),
        "amplitude-quasilinear" => histograms::chart(info, "3", &docs),
        "amplitude-growth" => histograms::chart(info, "4", &docs),
        "evolution-amplitude" => evolution::amplitude(info, &docs),
        "amplitude-final" => histograms::chart(info, "6", &docs),
        "angle-initial" => histograms::chart(info, "7", &docs),
        "angle-quasilinear" => histograms::chart(info, "8", &docs),
        "evolution-direction" => evolution::direction(info, &docs),
        "angle-final" => histograms::chart(info, "10", &docs),
        "eta" => correlations::eta(info, &docs, false),
        "eta2" => correlations::eta(info, &docs, true),
        "eta2-selections" => correlations::selections(info, &docs),
        // Every listed figure has its arm above; the tests render each one.
        _ => return Err(unknown(name)),
    }?;
    Ok(chart.to_svg())
}

fn unknown(name: &str) -> FigureError {
    FigureError::Unknown {
        name: name.to_string(),
        known: FIGURES
            .iter()
            .map(|f| f.name)
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// One input document with what every figure builder needs to know about it.
struct Doc<'a> {
    figure: &'static str,
    index: usize,
    count: usize,
    label: &'a str,
    root: &'a Value,
}

impl<'a> Doc<'a> {
    fn missing(&self, what: impl Into<String>) -> FigureError {
        FigureError::Missing {
            figure: self.figure.to_string(),
            document: self.label.to_string(),
            missing: what.into(),
        }
    }

    /// A top-level section that is present and not `null`.
    fn section(&self, key: &str, why: &str) -> Result<&'a Value, FigureError> {
        match self.root.get(key) {
            Some(Value::Null) | None => Err(self.missing(format!("`{key}` section{why}"))),
            Some(v) => Ok(v),
        }
    }

    /// The legend text of something of this document: prefixed by the document's label when
    /// several documents share the figure.
    fn prefixed(&self, text: &str) -> String {
        if self.count > 1 {
            format!("{}: {text}", self.label)
        } else {
            text.to_string()
        }
    }
}

/// A number, or `None` where it is absent, `null` or not finite.
fn num(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64).filter(|x| x.is_finite())
}

fn text<'v>(v: &'v Value, key: &str) -> Option<&'v str> {
    v.get(key).and_then(Value::as_str)
}

/// A number for a title: at most two decimals, trailing zeros dropped.
fn short(v: f64) -> String {
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// The variants of a figure in order of first appearance, so a variant keeps its style in every
/// panel and for every document.
#[derive(Default)]
struct Variants(Vec<(String, String)>);

impl Variants {
    fn index(&mut self, key: &str, label: impl FnOnce() -> String) -> usize {
        if let Some(i) = self.0.iter().position(|(k, _)| k == key) {
            return i;
        }
        self.0.push((key.to_string(), label()));
        self.0.len() - 1
    }
}

/// How a data series shows in the legend.
#[derive(Clone, Copy)]
struct Sample {
    line: bool,
    marker: bool,
}

/// The legend: with several documents one colour entry per document, then one grey entry per
/// variant for its pattern and marker; with one document one coloured entry per variant.
/// Reference curves follow with their own styles. Each panel's legend lists only the entries
/// of what it draws.
fn legend(
    docs: &[Doc<'_>],
    variants: &Variants,
    sample: Sample,
    references: Vec<LegendEntry>,
) -> Vec<LegendEntry> {
    let mut entries = Vec::new();
    if docs.len() > 1 {
        for doc in docs {
            entries.push(LegendEntry {
                label: doc.label.to_string(),
                stands: Stands::Document(doc.label.to_string()),
                style: Style {
                    width: 4.0,
                    dash: None,
                    ..Style::of(doc.index, 0, docs.len())
                },
                line: true,
                marker: false,
            });
        }
    }
    for (i, (key, label)) in variants.0.iter().enumerate() {
        let mut style = Style::of(0, i, 1);
        if docs.len() > 1 {
            style.colour = "#555555";
        }
        entries.push(LegendEntry {
            label: label.clone(),
            stands: Stands::Variant(key.clone()),
            style,
            line: sample.line,
            marker: sample.marker,
        });
    }
    entries.extend(references);
    entries
}

/// A chart from its panels, with the figure's title.
fn chart(
    info: &FigureInfo,
    panels: Vec<plot::Panel>,
    legend: Vec<LegendEntry>,
    notes: Vec<String>,
) -> Chart {
    Chart {
        name: info.name.to_string(),
        title: format!("{}: {}", info.paper, info.title),
        panels,
        legend,
        notes,
    }
}

/// Every (x, y) value a panel's series cover, for fitting its axes.
fn extent(series: &[Series]) -> Vec<(f64, f64)> {
    series.iter().flat_map(|s| s.mark.extent()).collect()
}
