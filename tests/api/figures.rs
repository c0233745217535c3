//! The SVG figures against the result documents they draw: `ttt analyze` runs on the committed
//! GADGET-4 fixture, and every drawn bar, point and curve is mapped back through its panel's
//! axis transform to the value in the document.

use std::process::Command;
use std::sync::OnceLock;

use crate::common::fixture;
use roxmltree::{Document, Node};
use serde_json::Value;
use tidal_torque::figures::{FIGURES, FigureError, render};

/// The fixture analysed with a further selection at z = 1.2, so that Fig. 12 has data.
const SPEC: &str = r#"{"haloes": {"softening": 0.011},
    "correlations": {"selections": [{"snapshot": "z1.2", "min_particles": 10}]}}"#;
/// The same simulation with smaller haloes admitted: a second, different document.
const SPEC_SMALL_HALOES: &str = r#"{"haloes": {"softening": 0.011, "min_particles": 50},
    "correlations": {"selections": [{"snapshot": "z1.2", "min_particles": 10}]}}"#;

fn analyze(spec_text: &str) -> Value {
    let dir = tempfile::tempdir().unwrap();
    let (spec, out) = (dir.path().join("spec.json"), dir.path().join("result.json"));
    std::fs::write(&spec, spec_text).unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ttt"));
    cmd.arg("analyze");
    for (i, label) in ["z50", "z3", "z1.2", "z0.6", "z0.2", "z0"]
        .iter()
        .enumerate()
    {
        cmd.arg("--snapshot").arg(format!(
            "{label}={}",
            fixture(&format!("format1/snapshot_{i:03}")).display()
        ));
    }
    let run = cmd
        .arg("--spec")
        .arg(&spec)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
}

fn document() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(|| analyze(SPEC))
}

fn second_document() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(|| analyze(SPEC_SMALL_HALOES))
}

fn svg(name: &str, docs: &[(&str, &Value)]) -> String {
    render(name, docs).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn class_is(node: &Node<'_, '_>, class: &str) -> bool {
    node.attribute("class")
        .is_some_and(|c| c.split_whitespace().any(|w| w == class))
}

fn all_of<'a, 'i>(node: Node<'a, 'i>, class: &str) -> Vec<Node<'a, 'i>> {
    node.descendants().filter(|n| class_is(n, class)).collect()
}

fn attr(node: &Node<'_, '_>, name: &str) -> f64 {
    node.attribute(name)
        .unwrap_or_else(|| panic!("no {name}"))
        .parse()
        .unwrap()
}

/// The page ↔ data transform a panel declares, implemented independently of the plotter.
struct Transform {
    left: f64,
    top: f64,
    width: f64,
    height: f64,
    x_log: bool,
    y_log: bool,
    x: (f64, f64),
    y: (f64, f64),
}

impl Transform {
    fn of(panel: &Node<'_, '_>) -> Self {
        Self {
            left: attr(panel, "data-left"),
            top: attr(panel, "data-top"),
            width: attr(panel, "data-width"),
            height: attr(panel, "data-height"),
            x_log: panel.attribute("data-x-scale") == Some("log"),
            y_log: panel.attribute("data-y-scale") == Some("log"),
            x: (attr(panel, "data-x-min"), attr(panel, "data-x-max")),
            y: (attr(panel, "data-y-min"), attr(panel, "data-y-max")),
        }
    }

    fn inverse(page: f64, origin: f64, size: f64, (lo, hi): (f64, f64), log: bool) -> f64 {
        let f = (page - origin) / size;
        if log {
            10f64.powf(lo.log10() + f * (hi.log10() - lo.log10()))
        } else {
            lo + f * (hi - lo)
        }
    }

    fn data_x(&self, px: f64) -> f64 {
        Self::inverse(px, self.left, self.width, self.x, self.x_log)
    }

    fn data_y(&self, py: f64) -> f64 {
        Self::inverse(
            self.top + self.height - py,
            0.0,
            self.height,
            self.y,
            self.y_log,
        )
    }

    /// The data size of the plotter's rounding to 0.01 px, with a margin.
    fn y_tolerance(&self) -> f64 {
        0.02 / self.height * (self.y.1 - self.y.0)
    }
}

/// The absolute commands of a path: (letter, numbers).
fn commands(d: &str) -> Vec<(char, Vec<f64>)> {
    let mut out: Vec<(char, Vec<f64>)> = Vec::new();
    let mut number = String::new();
    let flush = |number: &mut String, out: &mut Vec<(char, Vec<f64>)>| {
        if !number.is_empty() {
            out.last_mut().unwrap().1.push(number.parse().unwrap());
            number.clear();
        }
    };
    for c in d.chars() {
        if c.is_ascii_alphabetic() {
            flush(&mut number, &mut out);
            out.push((c, Vec::new()));
        } else if c == ',' || c == ' ' {
            flush(&mut number, &mut out);
        } else {
            number.push(c);
        }
    }
    flush(&mut number, &mut out);
    out
}

fn histograms<'a>(doc: &'a Value, tag: &str) -> Vec<&'a Value> {
    doc["histograms"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|h| h["figure"].as_str() == Some(tag))
        .collect()
}

fn counts(h: &Value) -> Vec<f64> {
    h["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect()
}

fn series_of<'a, 'i>(panel: Node<'a, 'i>, variant: &str) -> Node<'a, 'i> {
    all_of(panel, "series")
        .into_iter()
        .find(|s| s.attribute("data-variant") == Some(variant))
        .unwrap_or_else(|| panic!("no series {variant}"))
}

/// (x, y) page positions of a polyline path.
fn polyline(path: &Node<'_, '_>) -> Vec<(f64, f64)> {
    commands(path.attribute("d").unwrap())
        .into_iter()
        .map(|(_, v)| (v[0], v[1]))
        .collect()
}

#[test]
fn every_figure_renders_from_a_real_document_as_xml_with_labelled_axes() {
    let doc = document();
    for info in FIGURES {
        let text = svg(info.name, &[("job 1", doc)]);
        let xml = Document::parse(&text).unwrap_or_else(|e| panic!("{}: {e}", info.name));
        let root = xml.root_element();
        assert_eq!(root.tag_name().name(), "svg");
        assert_eq!(
            root.tag_name().namespace(),
            Some("http://www.w3.org/2000/svg")
        );
        let title = all_of(root, "title")[0].text().unwrap();
        assert!(title.starts_with(info.paper), "{title}");
        let panels = all_of(root, "panel");
        assert!(!panels.is_empty(), "{}", info.name);
        let expected_x = match info.name {
            n if n.starts_with("angle") => "θ [degrees]",
            n if n.starts_with("eta") => "r [Mpc/h] (comoving",
            n if n.starts_with("evolution") => "t / t_sel",
            "third-order" => "",
            _ => "L_",
        };
        for panel in &panels {
            let x = all_of(*panel, "x")[0].text().unwrap();
            let y = all_of(*panel, "y")[0].text().unwrap();
            assert!(x.contains(expected_x), "{}: x label {x}", info.name);
            assert!(!y.is_empty(), "{}", info.name);
            assert!(
                !all_of(*panel, "series").is_empty(),
                "{}: empty panel",
                info.name
            );
        }
        if info.name == "evolution-direction" {
            assert!(
                all_of(root, "y")
                    .iter()
                    .all(|y| y.text().unwrap().contains("[degrees]"))
            );
        }
        assert!(!all_of(root, "legend-entry").is_empty());
    }
}

#[test]
fn histogram_figures_draw_every_bin_of_every_tagged_histogram() {
    let doc = document();
    let text = svg("amplitude-initial", &[("job 1", doc)]);
    let xml = Document::parse(&text).unwrap();
    let panels = all_of(xml.root_element(), "panel");
    assert_eq!(panels.len(), 1);
    let tagged = histograms(doc, "1");
    let series = all_of(panels[0], "series");
    assert_eq!(
        series.len(),
        tagged.len(),
        "one series per tagged histogram"
    );
    for (s, h) in series.iter().zip(&tagged) {
        let path = s.first_element_child().unwrap();
        let bins = commands(path.attribute("d").unwrap())
            .iter()
            .filter(|c| c.0 == 'H')
            .count();
        assert_eq!(bins, counts(h).len());
    }
    // Fig. 6 has one panel per stopping rule, Fig. 2 one per table.
    let six = Document::parse(&svg("amplitude-final", &[("job 1", doc)]))
        .unwrap()
        .root_element()
        .descendants()
        .filter(|n| class_is(n, "panel"))
        .count();
    assert_eq!(six, 3);
    let two = svg("third-order", &[("job 1", doc)]);
    let xml = Document::parse(&two).unwrap();
    let panels = all_of(xml.root_element(), "panel");
    assert_eq!(panels.len(), 2);
    // The paper's layout: the angle above, with the random curve; the ratio below.
    assert!(
        all_of(panels[0], "x")[0]
            .text()
            .unwrap()
            .contains("θ [degrees]")
    );
    assert!(all_of(panels[0], "reference").len() == 1);
    assert_eq!(all_of(panels[1], "x")[0].text().unwrap(), "|L⁽³⁾| / |L⁽²⁾|");
}

#[test]
fn a_bar_height_and_its_edges_map_back_to_the_document() {
    let doc = document();
    let h = histograms(doc, "1")
        .into_iter()
        .find(|h| h["method"] == "tophat")
        .unwrap();
    let c = counts(h);
    let total = c.iter().sum::<f64>() + h["below"].as_f64().unwrap() + h["above"].as_f64().unwrap();
    let (peak, &max) = c
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap();
    let edges: Vec<f64> = h["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_f64().unwrap())
        .collect();

    let text = svg("amplitude-initial", &[("job 1", doc)]);
    let xml = Document::parse(&text).unwrap();
    let panel = all_of(xml.root_element(), "panel")[0];
    let t = Transform::of(&panel);
    let path = series_of(panel, "TTT/NB tophat")
        .first_element_child()
        .unwrap();
    let cmds = commands(path.attribute("d").unwrap());
    // M, then V/H per bin.
    let v = cmds[1 + 2 * peak].1[0];
    let height = t.data_y(v);
    assert!(
        (height - max / total).abs() < t.y_tolerance(),
        "{height} vs {}",
        max / total
    );
    let (left, right) = (cmds[2 * peak].1[0], cmds[2 + 2 * peak].1[0]);
    for (page, edge) in [(left, edges[peak]), (right, edges[peak + 1])] {
        assert!(
            (t.data_x(page) / edge - 1.0).abs() < 1e-3,
            "{} vs {edge}",
            t.data_x(page)
        );
    }
}

#[test]
fn amplitude_and_separation_axes_are_logarithmic() {
    let doc = document();
    for (name, unit) in [
        ("amplitude-initial", "L_model / L_true"),
        ("eta2", "r [Mpc/h]"),
    ] {
        let text = svg(name, &[("job 1", doc)]);
        let xml = Document::parse(&text).unwrap();
        let panel = all_of(xml.root_element(), "panel")[0];
        assert_eq!(panel.attribute("data-x-scale"), Some("log"));
        assert!(all_of(panel, "x")[0].text().unwrap().contains(unit));
        let ticks: Vec<(f64, f64)> = all_of(panel, "tick-x")
            .iter()
            .map(|n| (n.text().unwrap().parse::<f64>().unwrap(), attr(n, "x")))
            .collect();
        assert!(ticks.len() >= 3, "{name}: {ticks:?}");
        // Page position linear in log10 of the value: equal ratios, equal distances.
        let (a, b) = (ticks[0], ticks[ticks.len() - 1]);
        let per_decade = (b.1 - a.1) / (b.0 / a.0).log10();
        for &(v, x) in &ticks {
            assert!(
                (a.1 + per_decade * (v / a.0).log10() - x).abs() < 0.02,
                "{name}: {ticks:?}"
            );
        }
        assert!(
            ticks
                .iter()
                .any(|t| (t.0.log10() - t.0.log10().round()).abs() > 0.1)
        );
    }
}

#[test]
fn the_random_orientation_curve_holds_as_many_haloes_as_the_histogram() {
    let doc = document();
    let h = histograms(doc, "7")[0];
    let c = counts(h);
    let n: f64 = c.iter().sum();
    let edges: Vec<f64> = h["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_f64().unwrap())
        .collect();
    // Isotropic directions: the fraction between θ₁ and θ₂ is the solid angle over 4π,
    // (cos θ₁ − cos θ₂)/2; the document's expectation is n times that.
    for (i, r) in h["random"].as_array().unwrap().iter().enumerate() {
        let expected = n * (edges[i].to_radians().cos() - edges[i + 1].to_radians().cos()) / 2.0;
        assert!((r.as_f64().unwrap() - expected).abs() < 1e-9 * n, "bin {i}");
    }

    let text = svg("angle-initial", &[("job 1", doc)]);
    let xml = Document::parse(&text).unwrap();
    let panel = all_of(xml.root_element(), "panel")[0];
    let t = Transform::of(&panel);
    let random = all_of(panel, "reference")
        .into_iter()
        .find(|s| s.attribute("data-variant") == Some("random"))
        .expect("a random-orientation curve");
    let points: Vec<(f64, f64)> = polyline(&random.first_element_child().unwrap())
        .into_iter()
        .map(|(x, y)| (t.data_x(x), t.data_y(y)))
        .collect();
    let width = edges[1] - edges[0];
    let area: f64 = points
        .windows(2)
        .map(|w| (w[1].0 - w[0].0) * (w[0].1 + w[1].1) / 2.0)
        .sum();
    // Both are fractions of the haloes: the histogram's bins sum to 1.
    let bars: f64 = c.iter().map(|x| x / n).sum();
    assert!(
        (area / width - bars).abs() < 2e-3,
        "{} vs {bars}",
        area / width
    );
    // The curve peaks at 90° and vanishes at 0° and 180°.
    let peak = points.iter().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    assert!((peak.0 - 90.0).abs() <= 1.5, "{peak:?}");
    assert!(
        points[0].1.abs() < t.y_tolerance() && points.last().unwrap().1.abs() < t.y_tolerance()
    );
}

#[test]
fn eta2_points_bars_and_model_map_back_to_the_document() {
    let doc = document();
    let set = &doc["correlations"]["sets"][0];
    let variant = set["variants"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["name"] == "true_ic")
        .unwrap();
    let bins: Vec<&Value> = variant["bins"].as_array().unwrap().iter().collect();
    let shown: Vec<&&Value> = bins.iter().filter(|b| b["eta2"].is_number()).collect();
    let with_error = shown.iter().filter(|b| b["eta2_error"].is_number()).count();
    assert!(
        shown.len() >= 3 && shown.len() < bins.len(),
        "the fixture has null bins"
    );

    let text = svg("eta2", &[("job 1", doc)]);
    let xml = Document::parse(&text).unwrap();
    let panel = all_of(xml.root_element(), "panel")[0];
    let t = Transform::of(&panel);
    let series = series_of(panel, "true_ic");
    let points = all_of(series, "point");
    assert_eq!(points.len(), shown.len(), "null η₂ is skipped, not drawn");
    assert_eq!(
        all_of(series, "error-bar").len(),
        with_error,
        "null errors have no bar"
    );
    let (r, eta2) = (
        shown[0]["r"].as_f64().unwrap(),
        shown[0]["eta2"].as_f64().unwrap(),
    );
    assert!((t.data_x(attr(&points[0], "x")) / r - 1.0).abs() < 1e-3);
    assert!((t.data_y(attr(&points[0], "y")) - eta2).abs() < t.y_tolerance());

    // The model drawn for true_ic is a² times the document's η₂/a² curve.
    let model = &set["models"][0];
    let a = model["fits"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["variant"] == "true_ic" && f["model"] == "catelan_porciani")
        .unwrap()["amplitude"]["a"]
        .as_f64()
        .unwrap();
    let curve = all_of(panel, "model")
        .into_iter()
        .find(|s| s.attribute("data-variant") == Some("true_ic"))
        .expect("a model curve for true_ic");
    let drawn = polyline(&curve.first_element_child().unwrap());
    let first = &model["curve"][0];
    let expected = a * a * first["catelan_porciani"].as_f64().unwrap();
    assert!((t.data_x(drawn[0].0) / first["r"].as_f64().unwrap() - 1.0).abs() < 1e-3);
    assert!((t.data_y(drawn[0].1) - expected).abs() < t.y_tolerance());
}

#[test]
fn fig_11_shows_every_variant_as_the_paper_splits_them() {
    let doc = document();
    for name in ["eta", "eta2"] {
        let text = svg(name, &[("job 1", doc)]);
        let xml = Document::parse(&text).unwrap();
        let panels = all_of(xml.root_element(), "panel");
        let variants = |p: &Node<'_, '_>| -> Vec<String> {
            all_of(*p, "series")
                .iter()
                .map(|s| s.attribute("data-variant").unwrap().to_string())
                .collect()
        };
        assert_eq!(variants(&panels[0]), ["true_ic", "ttt_lagrangian"]);
        assert_eq!(
            variants(&panels[1]),
            ["true_select", "ttt_lagrangian", "ttt_select"]
        );
    }
}

#[test]
fn evolution_points_and_fits_map_back_to_the_document() {
    let doc = document();
    let points = doc["evolution"]["points"].as_array().unwrap();
    let text = svg("evolution-direction", &[("job 1", doc)]);
    let xml = Document::parse(&text).unwrap();
    let panels = all_of(xml.root_element(), "panel");
    let bottom = panels[1];
    let t = Transform::of(&bottom);
    let drawn = all_of(series_of(bottom, "mean"), "point");
    assert_eq!(drawn.len(), points.len());
    for (node, p) in drawn.iter().zip(points) {
        assert!((t.data_x(attr(node, "x")) - p["t_over_t_select"].as_f64().unwrap()).abs() < 1e-4);
        let mean = p["angle_to_ic_deg"]["mean"].as_f64().unwrap();
        assert!((t.data_y(attr(node, "y")) - mean).abs() < t.y_tolerance());
    }
    let fit = &doc["evolution"]["angle_to_ic_fit"];
    let (a, beta) = (
        fit["amplitude"].as_f64().unwrap(),
        fit["exponent"].as_f64().unwrap(),
    );
    let curve = all_of(bottom, "reference")
        .into_iter()
        .find(|s| s.attribute("data-variant") == Some("fit"))
        .unwrap();
    for (x, y) in polyline(&curve.first_element_child().unwrap())
        .into_iter()
        .step_by(40)
    {
        let tt = t.data_x(x);
        assert!((t.data_y(y) - a * tt.powf(beta)).abs() < 0.05, "t = {tt}");
    }

    // Fig. 5: the amplitude ratios on a log axis, with linear TTT growth ∝ t until it stops.
    let text = svg("evolution-amplitude", &[("job 1", doc)]);
    let xml = Document::parse(&text).unwrap();
    let bottom = all_of(xml.root_element(), "panel")[1];
    assert_eq!(bottom.attribute("data-y-scale"), Some("log"));
    let t = Transform::of(&bottom);
    let growth = all_of(bottom, "reference")
        .into_iter()
        .find(|s| s.attribute("data-variant") == Some("linear-ttt"))
        .unwrap();
    let line: Vec<(f64, f64)> = polyline(&growth.first_element_child().unwrap())
        .into_iter()
        .map(|(x, y)| (t.data_x(x), t.data_y(y)))
        .collect();
    let (t_ic, _) = line[0];
    assert!(
        (line[0].1 - 1.0).abs() < 1e-2,
        "growth starts at 1 at the IC time"
    );
    // Einstein–de Sitter: a²Ḋ ∝ t before the stop, then frozen.
    assert_eq!(doc["cosmology"]["omega_m"], 1.0);
    let early = line[10];
    assert!((early.1 / (early.0 / t_ic) - 1.0).abs() < 1e-2, "{early:?}");
    let (last, before) = (line[line.len() - 1], line[line.len() - 2]);
    assert!(
        (last.1 / before.1 - 1.0).abs() < 1e-9,
        "frozen after the stopping time"
    );
}

#[test]
fn several_documents_overlay_in_their_own_colours_with_a_legend() {
    let (a, b) = (document(), second_document());
    assert_ne!(
        a["haloes"].as_array().unwrap().len(),
        b["haloes"].as_array().unwrap().len()
    );
    for info in FIGURES {
        let one = svg(info.name, &[("job 1", a)]);
        let two = svg(info.name, &[("job 1", a), ("job 2", b)]);
        let (x1, x2) = (
            Document::parse(&one).unwrap(),
            Document::parse(&two).unwrap(),
        );
        let count = |x: &Document<'_>, doc: &str| {
            all_of(x.root_element(), "series")
                .iter()
                .filter(|s| s.attribute("data-document") == Some(doc))
                .count()
        };
        assert_eq!(count(&x2, "job 1"), count(&x1, "job 1"), "{}", info.name);
        assert!(count(&x2, "job 2") > 0, "{}", info.name);
        let legend: Vec<&str> = all_of(x2.root_element(), "legend-entry")
            .iter()
            .map(|e| e.attribute("data-label").unwrap())
            .collect();
        assert!(
            legend.contains(&"job 1") && legend.contains(&"job 2"),
            "{}: {legend:?}",
            info.name
        );
        // The two documents' series differ in colour.
        let colour = |doc: &str| {
            let series = all_of(x2.root_element(), "series")
                .into_iter()
                .find(|s| s.attribute("data-document") == Some(doc))
                .unwrap();
            series
                .descendants()
                .find_map(|n| n.attribute("stroke").or(n.attribute("color")))
                .unwrap()
                .to_string()
        };
        assert_ne!(colour("job 1"), colour("job 2"), "{}", info.name);
    }
}

#[test]
fn a_missing_section_is_a_named_error() {
    let mut doc = document().clone();
    doc["correlations"] = Value::Null;
    doc["evolution"] = Value::Null;
    for name in [
        "eta",
        "eta2",
        "eta2-selections",
        "evolution-amplitude",
        "evolution-direction",
    ] {
        let err = render(name, &[("job 7", &doc)]).unwrap_err();
        let FigureError::Missing {
            document, missing, ..
        } = &err
        else {
            panic!("{name}: {err}");
        };
        assert_eq!(document, "job 7");
        assert!(
            missing.contains("correlations") || missing.contains("evolution"),
            "{name}: {err}"
        );
        assert!(err.to_string().contains(name), "{err}");
    }
    // A job without further selections has no Fig. 12.
    let mut doc = document().clone();
    let sets = doc["correlations"]["sets"].as_array_mut().unwrap();
    sets.retain(|s| s["figure"] != "12");
    let err = render("eta2-selections", &[("job 8", &doc)]).unwrap_err();
    assert!(err.to_string().contains("Fig. 12"), "{err}");
    // The histograms still draw.
    assert!(render("angle-initial", &[("job 8", &doc)]).is_ok());
    // Malformed data is an error, not a panic.
    let mut doc = document().clone();
    doc["histograms"][1]["counts"] = serde_json::json!([1, 2]);
    assert!(matches!(
        render("angle-initial", &[("job 9", &doc)]),
        Err(FigureError::Missing { .. })
    ));
    assert!(matches!(
        render("fig-99", &[("job 1", document())]),
        Err(FigureError::Unknown { .. })
    ));
    assert!(matches!(
        render("eta", &[]),
        Err(FigureError::NoDocuments(_))
    ));
    for info in FIGURES {
        assert!(render(info.name, &[("empty", &serde_json::json!({}))]).is_err());
    }
}

#[test]
fn null_values_are_skipped_and_labels_are_escaped() {
    let mut doc = document().clone();
    doc["evolution"]["points"][2]["angle_to_ic_deg"]["mean"] = Value::Null;
    let label = r#"run <a> & "b""#;
    let text = svg("evolution-direction", &[(label, &doc)]);
    let xml = Document::parse(&text).unwrap();
    let bottom = all_of(xml.root_element(), "panel")[1];
    let n = doc["evolution"]["points"].as_array().unwrap().len();
    assert_eq!(all_of(series_of(bottom, "mean"), "point").len(), n - 1);
    assert!(!text.contains("NaN") && !text.contains("inf"));
    let two = svg("eta", &[(label, &doc), ("job 2", document())]);
    let xml = Document::parse(&two).unwrap();
    assert!(
        all_of(xml.root_element(), "legend-entry")
            .iter()
            .any(|e| e.attribute("data-label") == Some(label))
    );
}

#[test]
fn the_same_documents_give_the_same_bytes() {
    let doc = document();
    let copy: Value = serde_json::from_str(&serde_json::to_string(doc).unwrap()).unwrap();
    for info in FIGURES {
        assert_eq!(
            svg(info.name, &[("job 1", doc), ("job 2", second_document())]),
            svg(info.name, &[("job 1", &copy), ("job 2", second_document())]),
            "{}",
            info.name
        );
    }
}

/// A panel's legend lists exactly the variants and documents the panel draws, so a figure
/// whose panels show different series (Fig. 11: the IC-time spins above, the selection-time
/// ones below) has a different legend beside each.
#[test]
fn each_panels_legend_lists_what_that_panel_draws_and_nothing_else() {
    use std::collections::BTreeSet;
    for docs in [
        vec![("job 1", document())],
        vec![("job 1", document()), ("job 2", second_document())],
    ] {
        for info in FIGURES {
            let text = svg(info.name, &docs);
            let xml = Document::parse(&text).unwrap();
            let root = xml.root_element();
            let panels = all_of(root, "panel");
            let legends = all_of(root, "legend");
            assert_eq!(legends.len(), panels.len(), "{}", info.name);
            for (i, (panel, legend)) in panels.iter().zip(&legends).enumerate() {
                assert_eq!(legend.attribute("data-panel"), Some(i.to_string().as_str()));
                let entries = all_of(*legend, "legend-entry");
                let listed = |key: &str| -> BTreeSet<&str> {
                    entries
                        .iter()
                        .filter(|e| e.attribute("data-reference").is_none())
                        .filter_map(|e| e.attribute(key))
                        .collect()
                };
                let drawn = |key: &str| -> BTreeSet<&str> {
                    ["series", "model"]
                        .iter()
                        .flat_map(|class| all_of(*panel, class))
                        .filter_map(|s| s.attribute(key))
                        .collect()
                };
                let what = format!("{} panel {i} with {} documents", info.name, docs.len());
                assert_eq!(listed("data-variant"), drawn("data-variant"), "{what}");
                if docs.len() > 1 {
                    assert_eq!(listed("data-document"), drawn("data-document"), "{what}");
                }
                for reference in entries.iter().filter_map(|e| e.attribute("data-reference")) {
                    assert!(
                        all_of(*panel, "reference")
                            .iter()
                            .any(|r| r.attribute("data-variant") == Some(reference)),
                        "{what}: {reference}"
                    );
                }
            }
            if info.name == "eta" {
                let labels = |legend: &Node<'_, '_>| -> Vec<String> {
                    all_of(*legend, "legend-entry")
                        .iter()
                        .map(|e| e.attribute("data-label").unwrap().to_string())
                        .collect()
                };
                assert_ne!(labels(&legends[0]), labels(&legends[1]));
            }
        }
    }
}
