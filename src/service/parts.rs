//! What is stored of a succeeded job's result besides the document itself: its parts (the
//! tables, each histogram, the correlations, the figures' SVG, …) serialized once, and its
//! per-halo records. The worker makes them when it records the result and the result routes
//! when they bring an older result's parts up to date, so both use this module and neither
//! depends on the other.

use serde_json::Value;

/// The part names [`result_parts`] writes.
const TABLE_PARTS: [(&str, &[&str]); 5] = [
    ("tables/amplitude", &["tables", "amplitude"]),
    ("tables/angle", &["tables", "angle"]),
    ("evolution", &["evolution"]),
    ("subsamples", &["subsamples"]),
    ("unbinding", &["unbinding"]),
];

/// The parts the part routes serve, as (name, JSON text): each entry of [`TABLE_PARTS`],
/// `correlations`, `models` (per correlation set its selection, models and direct
/// amplitudes), `histograms/{i}` per histogram, and `histograms/rows`, which maps
/// `{table}:{row}` to the index of that row's histogram.
///
/// # Errors
/// Never in practice: a `Value` always serializes.
pub fn result_parts(doc: &Value) -> Result<Vec<(String, String)>, serde_json::Error> {
    let mut parts = Vec::new();
    for (name, path) in TABLE_PARTS {
        let part = path.iter().fold(doc, |v, k| &v[*k]);
        parts.push((name.to_string(), serde_json::to_string(part)?));
    }
    parts.push((
        "correlations".into(),
        serde_json::to_string(&doc["correlations"])?,
    ));
    let models: Vec<Value> = doc["correlations"]["sets"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|s| {
            serde_json::json!({
                "selection": s["selection"],
                "figure": s["figure"],
                "models": s["models"],
                "direct": s["direct"],
            })
        })
        .collect();
    parts.push(("models".into(), serde_json::to_string(&models)?));
    let histograms = doc["histograms"].as_array().map_or(&[][..], Vec::as_slice);
    for (i, h) in histograms.iter().enumerate() {
        parts.push((format!("histograms/{i}"), serde_json::to_string(h)?));
    }
    let mut rows = serde_json::Map::new();
    for table in ["amplitude", "angle"] {
        for (r, row) in doc["tables"][table]
            .as_array()
            .into_iter()
            .flatten()
            .enumerate()
        {
            let found = histograms
                .iter()
                .position(|h| h["table"] == table && ROW_KEY.iter().all(|k| h[*k] == row[*k]));
            if let Some(i) = found {
                rows.insert(format!("{table}:{r}"), i.into());
            }
        }
    }
    parts.push(("histograms/rows".into(), serde_json::to_string(&rows)?));
    // Every figure the document can draw, as the job's alone; a figure it lacks the data for
    // is simply not stored (its route then says why).
    for info in crate::figures::FIGURES {
        if let Ok(svg) = crate::figures::render(info.name, &[("", doc)]) {
            parts.push((format!("figures/{}.svg", info.name), svg));
        }
    }
    parts.push(("version".into(), PARTS_VERSION.into()));
    Ok(parts)
}

/// What [`result_parts`] writes, as a `version` part: parts of an older version (or none, for
/// results written before parts existed) are derived again from the document at the first
/// read.
pub const PARTS_VERSION: &str = "2";

/// The fields that name a table row and its histogram.
const ROW_KEY: [&str; 5] = ["comparison", "method", "z", "z_pair", "stopping"];

/// Each halo record of the document's `haloes`, in order, with its bound particle count (0
/// when the record has none): the rows the halo route pages through.
pub fn halo_rows(doc: &Value) -> Vec<(i64, String)> {
    doc["haloes"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|h| (h["n_bound"].as_i64().unwrap_or(0), h.to_string()))
        .collect()
}
