//! A small SVG plotter: stacked panels with linear or logarithmic axes, step histograms,
//! polylines, markers with error bars and, beside each panel, a legend of what that panel
//! draws.
//!
//! The fonts are sized for the figure shown at its natural width (the dashboard's one figure
//! per row): no label is under 12 px there, so a page that shrinks a figure to 90 % still
//! shows every label at 11 px or more.
//!
//! Hand-made rather than a plotting crate so that the output needs no font files (text is left
//! to the viewer's `sans-serif`), is byte-for-byte deterministic, and carries the axis transform
//! of every panel as `data-` attributes, which lets a reader (or a test) map any drawn coordinate
//! back to its data value.

use std::fmt::Write as _;

/// Width of the whole figure, px.
const WIDTH: f64 = 1060.0;
/// Font size of tick labels, axis labels and the legend, px; the smallest text drawn.
const FONT_SIZE: f64 = 13.0;
/// Font size of the notes under the legend, px.
const NOTE_SIZE: f64 = 12.0;
/// Left edge and width of every panel's plot area, px.
const PLOT_LEFT: f64 = 80.0;
const PLOT_WIDTH: f64 = 500.0;
/// Height of every panel's plot area, px.
const PLOT_HEIGHT: f64 = 250.0;
/// Vertical space of one panel: title above, tick labels and axis label below.
const PANEL_STRIDE: f64 = PLOT_HEIGHT + 90.0;
/// Top of the first panel's plot area, px (room for the figure title and the panel title).
const FIRST_TOP: f64 = 75.0;
/// Left edge of the legend column, px.
const LEGEND_LEFT: f64 = 610.0;
/// Height of one legend line, px.
const LEGEND_LINE: f64 = 20.0;

/// Colour-blind-safe colours (Okabe & Ito), dark enough on white.
const PALETTE: [&str; 7] = [
    "#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9", "#000000",
];
/// Line patterns by variant, after the paper's thick, thin and dotted histograms.
const LINES: [(f64, Option<&str>); 6] = [
    (2.4, None),
    (1.2, None),
    (1.6, Some("2 3")),
    (1.6, Some("7 4")),
    (1.4, Some("9 3 2 3")),
    (0.9, Some("4 2")),
];
/// Markers by variant, after the paper's filled circles, open squares and stars.
const MARKERS: [Marker; 6] = [
    Marker::Circle,
    Marker::Square,
    Marker::Star,
    Marker::Triangle,
    Marker::Diamond,
    Marker::Cross,
];

/// How an axis maps data to the page.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scale {
    Linear,
    Log,
}

impl Scale {
    fn name(self) -> &'static str {
        match self {
            Scale::Linear => "linear",
            Scale::Log => "log",
        }
    }

    /// The coordinate in which the axis is linear; `None` where the scale cannot show `v`.
    fn forward(self, v: f64) -> Option<f64> {
        match self {
            _ if !v.is_finite() => None,
            Scale::Linear => Some(v),
            Scale::Log if v > 0.0 => Some(v.log10()),
            Scale::Log => None,
        }
    }
}

/// One axis: its label (with units), scale and the data range shown.
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    pub label: String,
    pub scale: Scale,
    pub min: f64,
    pub max: f64,
}

impl Axis {
    /// An axis whose range covers `values` (non-finite ones, and non-positive ones on a log
    /// axis, ignored), widened to round tick values; `include` values are always covered
    /// (e.g. 0 for a count). Without any value the range is `fallback`.
    pub fn fit(
        label: impl Into<String>,
        scale: Scale,
        values: impl IntoIterator<Item = f64>,
        include: &[f64],
        fallback: (f64, f64),
    ) -> Self {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in values.into_iter().chain(include.iter().copied()) {
            if scale.forward(v).is_some() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        if lo > hi {
            (lo, hi) = fallback;
        }
        let (min, max) = match scale {
            Scale::Linear => {
                if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
                    (lo, hi) = (lo - 0.5, hi + 0.5);
                }
                let step = nice_step((hi - lo) / 5.0);
                ((lo / step).floor() * step, (hi / step).ceil() * step)
            }
            Scale::Log => {
                let (mut a, mut b) = (round_down_125(lo), round_up_125(hi));
                if b <= a {
                    (a, b) = (a / 10.0, b * 10.0);
                }
                (a, b)
            }
        };
        Self {
            label: label.into(),
            scale,
            min,
            max,
        }
    }

    /// An axis with an explicit range.
    pub fn fixed(label: impl Into<String>, scale: Scale, min: f64, max: f64) -> Self {
        Self {
            label: label.into(),
            scale,
            min,
            max,
        }
    }

    /// The fraction (0 at `min`, 1 at `max`) of the axis where `v` falls.
    fn fraction(&self, v: f64) -> Option<f64> {
        let (a, b, x) = (
            self.scale.forward(self.min)?,
            self.scale.forward(self.max)?,
            self.scale.forward(v)?,
        );
        Some((x - a) / (b - a))
    }

    /// Tick values and their labels.
    fn ticks(&self) -> Vec<(f64, String)> {
        match self.scale {
            Scale::Linear => {
                let step = nice_step((self.max - self.min) / 5.0);
                let (first, last) = (
                    (self.min / step - 1e-9).ceil() as i64,
                    (self.max / step + 1e-9).floor() as i64,
                );
                let decimals =
                    (-step.log10().floor()).max(0.0) as usize + usize::from(is_quarter_step(step));
                (first..=last)
                    .map(|i| {
                        let v = i as f64 * step;
                        (v, trim_number(&format!("{v:.decimals$}")))
                    })
                    .collect()
            }
            Scale::Log => {
                let (a, b) = (
                    (self.min.log10() + 1e-9).floor() as i32,
                    (self.max.log10() - 1e-9).ceil() as i32,
                );
                // Within three decades the 2 and 5 of each decade are labelled too.
                let mantissas: &[f64] = if b - a <= 3 { &[1.0, 2.0, 5.0] } else { &[1.0] };
                (a..=b)
                    .flat_map(|k| mantissas.iter().map(move |m| (m, k)))
                    .map(|(m, k)| (m * 10f64.powi(k), k))
                    .filter(|&(v, _)| v >= self.min * (1.0 - 1e-9) && v <= self.max * (1.0 + 1e-9))
                    .map(|(v, k)| {
                        let label = if (-3..=4).contains(&k) {
                            trim_number(&format!("{v:.prec$}", prec = (-k).max(0) as usize))
                        } else {
                            format!("{}e{k}", (v / 10f64.powi(k)).round())
                        };
                        (v, label)
                    })
                    .collect()
            }
        }
    }
}

/// The largest 1, 2 or 5 times a power of ten not above `v` (> 0).
fn round_down_125(v: f64) -> f64 {
    let power = 10f64.powf(v.log10().floor());
    [5.0, 2.0, 1.0]
        .into_iter()
        .map(|m| m * power)
        .find(|&x| x <= v * (1.0 + 1e-9))
        .unwrap_or(power)
}

/// The smallest 1, 2 or 5 times a power of ten not below `v` (> 0).
fn round_up_125(v: f64) -> f64 {
    let power = 10f64.powf(v.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * power)
        .find(|&x| x >= v * (1.0 - 1e-9))
        .unwrap_or(10.0 * power)
}

/// 1, 2, 2.5 or 5 times a power of ten, at least `raw`.
fn nice_step(raw: f64) -> f64 {
    let raw = if raw > 0.0 && raw.is_finite() {
        raw
    } else {
        1.0
    };
    let power = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .map(|m| m * power)
        .find(|&s| s >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * power)
}

fn is_quarter_step(step: f64) -> bool {
    let mantissa = step / 10f64.powf(step.log10().floor());
    (mantissa - 2.5).abs() < 1e-9
}

/// "0.50" → "0.5", "2.00" → "2", "-0" → "0".
fn trim_number(s: &str) -> String {
    let t = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    };
    if t == "-0" { "0".into() } else { t.into() }
}

/// A marker shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Marker {
    Circle,
    Square,
    Star,
    Triangle,
    Diamond,
    Cross,
}

impl Marker {
    fn id(self) -> &'static str {
        match self {
            Marker::Circle => "m-circle",
            Marker::Square => "m-square",
            Marker::Star => "m-star",
            Marker::Triangle => "m-triangle",
            Marker::Diamond => "m-diamond",
            Marker::Cross => "m-cross",
        }
    }
}

/// The symbols the markers refer to: `currentColor` takes the colour of each use.
const MARKER_DEFS: &str = concat!(
    r#"<symbol id="m-circle" overflow="visible"><circle r="3.6" fill="currentColor"/></symbol>"#,
    r#"<symbol id="m-square" overflow="visible"><rect x="-3.4" y="-3.4" width="6.8" height="6.8" fill="white" stroke="currentColor" stroke-width="1.4"/></symbol>"#,
    r#"<symbol id="m-star" overflow="visible"><path d="M0,-4.6L1.1,-1.5L4.4,-1.4L1.8,0.6L2.7,3.7L0,1.9L-2.7,3.7L-1.8,0.6L-4.4,-1.4L-1.1,-1.5Z" fill="currentColor"/></symbol>"#,
    r#"<symbol id="m-triangle" overflow="visible"><path d="M0,-4.2L3.8,2.6L-3.8,2.6Z" fill="white" stroke="currentColor" stroke-width="1.4"/></symbol>"#,
    r#"<symbol id="m-diamond" overflow="visible"><path d="M0,-4.4L3.4,0L0,4.4L-3.4,0Z" fill="currentColor"/></symbol>"#,
    r#"<symbol id="m-cross" overflow="visible"><path d="M-3.5,-3.5L3.5,3.5M-3.5,3.5L3.5,-3.5" stroke="currentColor" stroke-width="1.6"/></symbol>"#,
);

/// The look of one series.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Style {
    pub colour: &'static str,
    pub width: f64,
    pub dash: Option<&'static str>,
    pub marker: Marker,
}

impl Style {
    /// The style of variant `variant` of document `document`: with one document, colour,
    /// pattern and marker all follow the variant; with several, the colour names the document
    /// and the pattern and marker the variant.
    pub fn of(document: usize, variant: usize, documents: usize) -> Self {
        let colour = if documents > 1 {
            PALETTE[document % PALETTE.len()]
        } else {
            PALETTE[variant % PALETTE.len()]
        };
        let (width, dash) = LINES[variant % LINES.len()];
        Self {
            colour,
            width,
            dash,
            marker: MARKERS[variant % MARKERS.len()],
        }
    }

    /// A reference curve (random orientations, a fit): thin, dashed, in `colour`.
    pub fn reference(colour: &'static str, dash: Option<&'static str>) -> Self {
        Self {
            colour,
            width: 1.3,
            dash,
            marker: Marker::Circle,
        }
    }

    /// The colour of document `document` when there are several, black otherwise.
    pub fn document_colour(document: usize, documents: usize) -> &'static str {
        if documents > 1 {
            PALETTE[document % PALETTE.len()]
        } else {
            "#000000"
        }
    }

    fn stroke(&self) -> String {
        let mut s = format!(
            r#"stroke="{}" stroke-width="{}" fill="none""#,
            self.colour, self.width
        );
        if let Some(d) = self.dash {
            let _ = write!(s, r#" stroke-dasharray="{d}""#);
        }
        s
    }
}

/// One point with an optional error bar (low, high) in data units.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Datum {
    pub x: f64,
    pub y: f64,
    pub bar: Option<(f64, f64)>,
}

/// What a series draws.
#[derive(Debug, Clone)]
pub(crate) enum Mark {
    /// A histogram outline over `edges` (one more than `heights`).
    Step { edges: Vec<f64>, heights: Vec<f64> },
    /// A polyline; a point the axes cannot show breaks it.
    Line(Vec<(f64, f64)>),
    /// Markers with error bars.
    Points(Vec<Datum>),
}

impl Mark {
    /// Every value the axes must cover, as (x, y) pairs.
    pub fn extent(&self) -> Vec<(f64, f64)> {
        match self {
            Mark::Step { edges, heights } => heights
                .iter()
                .enumerate()
                .flat_map(|(i, &h)| [(edges[i], h), (edges[i + 1], h)])
                .collect(),
            Mark::Line(points) => points.clone(),
            Mark::Points(data) => data
                .iter()
                .flat_map(|d| {
                    let (lo, hi) = d.bar.unwrap_or((d.y, d.y));
                    [(d.x, d.y), (d.x, lo), (d.x, hi)]
                })
                .collect(),
        }
    }
}

/// What a series is, for the reader of the SVG: a job's data, a model drawn for it, or a
/// reference curve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    Data,
    Model,
    Reference,
}

impl Role {
    fn class(self) -> &'static str {
        match self {
            Role::Data => "series",
            Role::Model => "model",
            Role::Reference => "reference",
        }
    }
}

/// The series a legend entry stands for, so that a panel's legend lists only what the panel
/// draws.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Stands {
    /// Every series of this document (its colour, when several documents share a figure).
    Document(String),
    /// The data and model series of this variant, of any document.
    Variant(String),
    /// The reference curves of this document (empty for those of none) and variant.
    Reference { document: String, variant: String },
    /// Something drawn in the panel of this index only.
    Panel(usize),
}

impl Stands {
    /// Whether the entry belongs in the legend of panel `index`.
    fn shown_in(&self, index: usize, panel: &Panel) -> bool {
        let any = |f: &dyn Fn(&Series) -> bool| panel.series.iter().any(f);
        match self {
            Stands::Document(document) => any(&|s| &s.document == document),
            Stands::Variant(variant) => {
                any(&|s| s.role != Role::Reference && &s.variant == variant)
            }
            Stands::Reference { document, variant } => any(&|s| {
                s.role == Role::Reference && &s.document == document && &s.variant == variant
            }),
            Stands::Panel(i) => *i == index,
        }
    }

    /// The `data-` attribute that says so in the SVG.
    fn attribute(&self) -> String {
        match self {
            Stands::Document(d) => format!(r#" data-document="{}""#, escape(d)),
            Stands::Variant(v) => format!(r#" data-variant="{}""#, escape(v)),
            Stands::Reference { document, variant } => format!(
                r#" data-reference="{}" data-document="{}""#,
                escape(variant),
                escape(document)
            ),
            Stands::Panel(i) => format!(r#" data-panel="{i}""#),
        }
    }
}

/// One drawn series.
#[derive(Debug, Clone)]
pub(crate) struct Series {
    pub role: Role,
    /// The document's legend label; empty for curves that belong to no document.
    pub document: String,
    /// The variant's key (e.g. `tophat`, `true_ic`).
    pub variant: String,
    pub style: Style,
    pub mark: Mark,
}

/// One panel: a plot area with its axes and series.
#[derive(Debug, Clone)]
pub(crate) struct Panel {
    pub title: String,
    pub x: Axis,
    pub y: Axis,
    pub series: Vec<Series>,
    /// Horizontal guide lines (e.g. zero correlation), dotted grey.
    pub guides: Vec<f64>,
}

/// One legend line: a sample of the style and its text.
#[derive(Debug, Clone)]
pub(crate) struct LegendEntry {
    pub label: String,
    /// What it stands for: the panels whose legend lists it.
    pub stands: Stands,
    pub style: Style,
    pub line: bool,
    pub marker: bool,
}

/// A whole figure.
#[derive(Debug, Clone)]
pub(crate) struct Chart {
    pub name: String,
    pub title: String,
    pub panels: Vec<Panel>,
    /// Every entry any panel's legend may list; each panel lists those its series stand for.
    pub legend: Vec<LegendEntry>,
    /// Lines of explanation under the first panel's legend, for the whole figure.
    pub notes: Vec<String>,
}

/// Text escaped for XML (and HTML) content and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // Control characters are not allowed in XML 1.0.
            c if (c as u32) < 0x20 && !matches!(c, '\t' | '\n' | '\r') => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// Page coordinates of one panel's plot area.
struct Frame<'a> {
    left: f64,
    top: f64,
    x: &'a Axis,
    y: &'a Axis,
}

impl Frame<'_> {
    fn px(&self, v: f64) -> Option<f64> {
        self.x.fraction(v).map(|f| self.left + f * PLOT_WIDTH)
    }

    fn py(&self, v: f64) -> Option<f64> {
        self.y
            .fraction(v)
            .map(|f| self.top + (1.0 - f) * PLOT_HEIGHT)
    }

    /// The page y of `v`, pinned to just outside the plot area where the axis cannot show it
    /// (a zero count on a log axis), so a histogram outline stays connected; the clip hides it.
    fn py_pinned(&self, v: f64) -> f64 {
        self.py(v).unwrap_or(self.top + PLOT_HEIGHT + 1.0)
    }
}

impl Chart {
    /// The complete standalone SVG document.
    pub fn to_svg(&self) -> String {
        let legends = self.legends();
        let legend_bottom = legends.last().map_or(FIRST_TOP, |(top, entries)| {
            let notes = if legends.len() == 1 {
                self.notes.len()
            } else {
                0
            };
            top + LEGEND_LINE * (entries.len() + notes + 1) as f64 + 10.0
        });
        let panels_bottom = FIRST_TOP + PANEL_STRIDE * self.panels.len() as f64 - 20.0;
        let height = panels_bottom.max(legend_bottom).ceil();
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<?xml version="1.0" encoding="UTF-8"?>
<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="sans-serif" font-size="{FONT_SIZE}" data-figure="{}">
<title>{}</title>
<defs>{MARKER_DEFS}"#,
            escape(&self.name),
            escape(&self.title)
        );
        for i in 0..self.panels.len() {
            let top = FIRST_TOP + PANEL_STRIDE * i as f64;
            let _ = write!(
                s,
                r#"<clipPath id="clip-{i}"><rect x="{PLOT_LEFT}" y="{top}" width="{PLOT_WIDTH}" height="{PLOT_HEIGHT}"/></clipPath>"#
            );
        }
        s.push_str("</defs>\n");
        let _ = writeln!(
            s,
            r#"<rect width="{WIDTH}" height="{height}" fill="white"/>
<text class="title" x="{}" y="24" text-anchor="middle" font-size="17" font-weight="bold">{}</text>"#,
            WIDTH / 2.0,
            escape(&self.title)
        );
        for (i, panel) in self.panels.iter().enumerate() {
            panel_svg(&mut s, i, panel);
        }
        for (i, (top, entries)) in legends.iter().enumerate() {
            let notes: &[String] = if i == 0 { &self.notes } else { &[] };
            legend_svg(&mut s, i, *top, entries, notes);
        }
        s.push_str("</svg>\n");
        s
    }

    /// Each panel's legend: its top and the entries of what the panel draws. A legend starts
    /// level with its panel, or below the one before (and the first one's notes) if that is
    /// longer than its panel.
    fn legends(&self) -> Vec<(f64, Vec<&LegendEntry>)> {
        let mut out: Vec<(f64, Vec<&LegendEntry>)> = Vec::new();
        for (i, panel) in self.panels.iter().enumerate() {
            let entries: Vec<&LegendEntry> = self
                .legend
                .iter()
                .filter(|e| e.stands.shown_in(i, panel))
                .collect();
            let below = out.last().map_or(FIRST_TOP, |(top, previous)| {
                let notes = if i == 1 { self.notes.len() } else { 0 };
                top + LEGEND_LINE * (previous.len() + notes + 1) as f64 + 10.0
            });
            out.push(((FIRST_TOP + PANEL_STRIDE * i as f64).max(below), entries));
        }
        out
    }
}

/// One panel's legend from `top`, with `notes` under it.
fn legend_svg(s: &mut String, panel: usize, top: f64, entries: &[&LegendEntry], notes: &[String]) {
    let _ = writeln!(s, r#"<g class="legend" data-panel="{panel}">"#);
    for (i, entry) in entries.iter().enumerate() {
        let y = top + LEGEND_LINE * i as f64;
        let (x0, x1) = (LEGEND_LEFT, LEGEND_LEFT + 34.0);
        let _ = write!(
            s,
            r#"<g class="legend-entry" data-label="{}"{}>"#,
            escape(&entry.label),
            entry.stands.attribute()
        );
        if entry.line {
            let _ = write!(s, r#"<path d="M{x0},{y}H{x1}" {}/>"#, entry.style.stroke());
        }
        if entry.marker {
            let _ = write!(
                s,
                r##"<use href="#{}" x="{}" y="{y}" color="{}"/>"##,
                entry.style.marker.id(),
                (x0 + x1) / 2.0,
                entry.style.colour
            );
        }
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}">{}</text></g>"#,
            x1 + 8.0,
            y + 4.0,
            escape(&entry.label)
        );
    }
    for (i, note) in notes.iter().enumerate() {
        let y = top + LEGEND_LINE * (entries.len() + i) as f64 + 12.0;
        let _ = writeln!(
            s,
            r##"<text class="note" x="{LEGEND_LEFT}" y="{y}" font-size="{NOTE_SIZE}" fill="#444444">{}</text>"##,
            escape(note)
        );
    }
    s.push_str("</g>\n");
}

fn panel_svg(s: &mut String, index: usize, panel: &Panel) {
    let top = FIRST_TOP + PANEL_STRIDE * index as f64;
    let frame = Frame {
        left: PLOT_LEFT,
        top,
        x: &panel.x,
        y: &panel.y,
    };
    let bottom = top + PLOT_HEIGHT;
    let right = PLOT_LEFT + PLOT_WIDTH;
    let _ = writeln!(
        s,
        r#"<g class="panel" data-left="{PLOT_LEFT}" data-top="{top}" data-width="{PLOT_WIDTH}" data-height="{PLOT_HEIGHT}" data-x-scale="{}" data-x-min="{}" data-x-max="{}" data-y-scale="{}" data-y-min="{}" data-y-max="{}">"#,
        panel.x.scale.name(),
        panel.x.min,
        panel.x.max,
        panel.y.scale.name(),
        panel.y.min,
        panel.y.max
    );
    let _ = writeln!(
        s,
        r#"<text class="panel-title" x="{}" y="{}" text-anchor="middle" font-size="14">{}</text>"#,
        PLOT_LEFT + PLOT_WIDTH / 2.0,
        top - 10.0,
        escape(&panel.title)
    );
    // Ticks and grid.
    s.push_str(r#"<g class="ticks">"#);
    for (v, label) in panel.x.ticks() {
        if let Some(x) = frame.px(v) {
            let _ = write!(
                s,
                r##"<path d="M{x:.2},{top}V{bottom}" stroke="#e6e6e6"/><path d="M{x:.2},{bottom}v5" stroke="#000000"/><text class="tick-x" x="{x:.2}" y="{}" text-anchor="middle">{}</text>"##,
                bottom + 18.0,
                escape(&label)
            );
        }
    }
    for (v, label) in panel.y.ticks() {
        if let Some(y) = frame.py(v) {
            let _ = write!(
                s,
                r##"<path d="M{PLOT_LEFT},{y:.2}H{right}" stroke="#e6e6e6"/><path d="M{PLOT_LEFT},{y:.2}h-5" stroke="#000000"/><text class="tick-y" x="{}" y="{:.2}" text-anchor="end">{}</text>"##,
                PLOT_LEFT - 8.0,
                y + 4.0,
                escape(&label)
            );
        }
    }
    s.push_str("</g>\n");
    let _ = writeln!(
        s,
        r#"<text class="axis-label x" x="{}" y="{}" text-anchor="middle">{}</text>"#,
        PLOT_LEFT + PLOT_WIDTH / 2.0,
        bottom + 40.0,
        escape(&panel.x.label)
    );
    let (lx, ly) = (PLOT_LEFT - 55.0, top + PLOT_HEIGHT / 2.0);
    let _ = writeln!(
        s,
        r#"<text class="axis-label y" x="{lx}" y="{ly}" text-anchor="middle" transform="rotate(-90 {lx} {ly})">{}</text>"#,
        escape(&panel.y.label)
    );
    let _ = writeln!(s, r#"<g clip-path="url(#clip-{index})">"#);
    for &g in &panel.guides {
        if let Some(y) = frame.py(g) {
            let _ = writeln!(
                s,
                r##"<path class="guide" d="M{PLOT_LEFT},{y:.2}H{right}" stroke="#888888" stroke-dasharray="1 3"/>"##
            );
        }
    }
    for series in &panel.series {
        series_svg(s, &frame, series);
    }
    s.push_str("</g>\n");
    let _ = writeln!(
        s,
        r#"<rect class="frame" x="{PLOT_LEFT}" y="{top}" width="{PLOT_WIDTH}" height="{PLOT_HEIGHT}" fill="none" stroke="black"/>"#
    );
    s.push_str("</g>\n");
}

fn series_svg(s: &mut String, frame: &Frame<'_>, series: &Series) {
    let _ = write!(
        s,
        r#"<g class="{}" data-document="{}" data-variant="{}">"#,
        series.role.class(),
        escape(&series.document),
        escape(&series.variant)
    );
    let style = &series.style;
    match &series.mark {
        Mark::Step { edges, heights } => {
            // M(x0, base) then, per bin, V(height) H(right edge): one H per bin.
            let base = frame.py_pinned(frame.y.min);
            let mut d = String::new();
            if let Some(x0) = edges.first().and_then(|&e| frame.px(e)) {
                let _ = write!(d, "M{x0:.2},{base:.2}");
                for (i, &h) in heights.iter().enumerate() {
                    let x = frame.px(edges[i + 1]).unwrap_or(x0);
                    let _ = write!(d, "V{:.2}H{x:.2}", frame.py_pinned(h));
                }
                let _ = write!(d, "V{base:.2}");
            }
            let _ = write!(s, r#"<path class="step" d="{d}" {}/>"#, style.stroke());
        }
        Mark::Line(points) => {
            let mut d = String::new();
            let mut pen_down = false;
            for &(x, y) in points {
                match (frame.px(x), frame.py(y)) {
                    (Some(px), Some(py)) => {
                        let _ = write!(d, "{}{px:.2},{py:.2}", if pen_down { "L" } else { "M" });
                        pen_down = true;
                    }
                    _ => pen_down = false,
                }
            }
            let _ = write!(s, r#"<path class="line" d="{d}" {}/>"#, style.stroke());
        }
        Mark::Points(data) => {
            for datum in data {
                let (Some(x), Some(y)) = (frame.px(datum.x), frame.py(datum.y)) else {
                    continue;
                };
                if let Some((lo, hi)) = datum.bar {
                    // An end the axis cannot show (≤ 0 on a log axis) runs off the plot.
                    let y_lo = frame.py(lo).unwrap_or(frame.top + PLOT_HEIGHT + 1.0);
                    if let Some(y_hi) = frame.py(hi) {
                        let _ = write!(
                            s,
                            r#"<path class="error-bar" d="M{x:.2},{y_lo:.2}V{y_hi:.2}" stroke="{}" stroke-width="1"/>"#,
                            style.colour
                        );
                    }
                }
                let _ = write!(
                    s,
                    r##"<use class="point" href="#{}" x="{x:.2}" y="{y:.2}" color="{}"/>"##,
                    style.marker.id(),
                    style.colour
                );
            }
        }
    }
    s.push_str("</g>\n");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps_are_one_two_two_and_a_half_or_five_times_a_power_of_ten() {
        assert_eq!(nice_step(0.13), 0.2);
        assert_eq!(nice_step(0.21), 0.25);
        assert_eq!(nice_step(3.0), 5.0);
        assert_eq!(nice_step(7.0), 10.0);
        assert_eq!(nice_step(36.0), 50.0);
    }

    #[test]
    fn linear_axes_widen_to_round_ticks_that_cover_the_data() {
        let axis = Axis::fit("y", Scale::Linear, [0.03, 0.41], &[0.0], (0.0, 1.0));
        assert_eq!((axis.min, axis.max), (0.0, 0.5));
        let labels: Vec<String> = axis.ticks().into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["0", "0.1", "0.2", "0.3", "0.4", "0.5"]);
    }

    #[test]
    fn log_axes_end_on_one_two_five_and_skip_values_they_cannot_show() {
        let axis = Axis::fit("x", Scale::Log, [0.0, -1.0, 0.3, 42.0], &[], (1.0, 10.0));
        assert_eq!((axis.min, axis.max), (0.2, 50.0));
        assert_eq!(axis.fraction(0.0), None);
        let axis = Axis::fit("x", Scale::Log, [0.001, 1000.0], &[], (1.0, 10.0));
        assert_eq!(axis.fraction(1.0), Some(0.5));
        let labels: Vec<String> = axis.ticks().into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["0.001", "0.01", "0.1", "1", "10", "100", "1000"]);
        let axis = Axis::fit("r", Scale::Log, [0.3, 20.0], &[], (1.0, 10.0));
        assert_eq!((axis.min, axis.max), (0.2, 20.0));
        let labels: Vec<String> = axis.ticks().into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["0.2", "0.5", "1", "2", "5", "10", "20"]);
    }

    fn series(role: Role, document: &str, variant: &str) -> Series {
        Series {
            role,
            document: document.into(),
            variant: variant.into(),
            style: Style::of(0, 0, 1),
            mark: Mark::Line(vec![(0.0, 0.0), (1.0, 1.0)]),
        }
    }

    fn entry(label: &str, stands: Stands) -> LegendEntry {
        LegendEntry {
            label: label.into(),
            stands,
            style: Style::of(0, 0, 1),
            line: true,
            marker: false,
        }
    }

    #[test]
    fn each_panels_legend_lists_only_what_that_panel_draws() {
        let panel = |series: Vec<Series>| Panel {
            title: "p".into(),
            x: Axis::fixed("x", Scale::Linear, 0.0, 1.0),
            y: Axis::fixed("y", Scale::Linear, 0.0, 1.0),
            series,
            guides: Vec::new(),
        };
        let chart = Chart {
            name: "test".into(),
            title: "Test".into(),
            panels: vec![
                panel(vec![
                    series(Role::Data, "job 1", "a"),
                    series(Role::Data, "job 1", "b"),
                ]),
                panel(vec![
                    series(Role::Data, "job 2", "b"),
                    series(Role::Model, "job 2", "c"),
                    series(Role::Reference, "", "random"),
                ]),
            ],
            legend: vec![
                entry("job 1", Stands::Document("job 1".into())),
                entry("job 2", Stands::Document("job 2".into())),
                entry("A", Stands::Variant("a".into())),
                entry("B", Stands::Variant("b".into())),
                entry("C", Stands::Variant("c".into())),
                // A reference curve of that name, but of another document: not drawn.
                entry(
                    "job 1 random",
                    Stands::Reference {
                        document: "job 1".into(),
                        variant: "random".into(),
                    },
                ),
                entry(
                    "random",
                    Stands::Reference {
                        document: String::new(),
                        variant: "random".into(),
                    },
                ),
                entry("fit below", Stands::Panel(1)),
            ],
            notes: vec!["a note".into()],
        };
        let labels: Vec<Vec<&str>> = chart
            .legends()
            .iter()
            .map(|(_, entries)| entries.iter().map(|e| e.label.as_str()).collect())
            .collect();
        assert_eq!(
            labels,
            [
                vec!["job 1", "A", "B"],
                vec!["job 2", "B", "C", "random", "fit below"]
            ]
        );
        let svg = chart.to_svg();
        assert_eq!(svg.matches(r#"<g class="legend" data-panel="#).count(), 2);
        assert_eq!(svg.matches(r#"class="note""#).count(), 1);
        // The second legend starts level with its panel, below the first legend and its note.
        let tops: Vec<f64> = chart.legends().iter().map(|(top, _)| *top).collect();
        assert_eq!(tops, [FIRST_TOP, FIRST_TOP + PANEL_STRIDE]);
    }

    #[test]
    fn a_long_legend_pushes_the_next_one_down_and_the_figure_grows() {
        let panel = Panel {
            title: "p".into(),
            x: Axis::fixed("x", Scale::Linear, 0.0, 1.0),
            y: Axis::fixed("y", Scale::Linear, 0.0, 1.0),
            series: vec![series(Role::Data, "", "a")],
            guides: Vec::new(),
        };
        let legend: Vec<LegendEntry> = (0..30)
            .map(|i| entry(&format!("entry {i}"), Stands::Variant("a".into())))
            .collect();
        let chart = Chart {
            name: "test".into(),
            title: "Test".into(),
            panels: vec![panel.clone(), panel],
            legend,
            notes: Vec::new(),
        };
        let legends = chart.legends();
        let first_bottom = FIRST_TOP + LEGEND_LINE * 30.0;
        assert!(legends[1].0 > first_bottom, "{}", legends[1].0);
        let svg = chart.to_svg();
        let height = legends[1].0 + LEGEND_LINE * 30.0;
        assert!(svg.contains(&format!(
            r#"height="{}""#,
            (height + LEGEND_LINE + 10.0).ceil()
        )));
    }

    #[test]
    fn text_is_escaped_for_xml() {
        assert_eq!(
            escape(r#"a<b & "c" 'd'>"#),
            "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;"
        );
        assert_eq!(escape("x\u{1}y"), "x y");
    }
}
