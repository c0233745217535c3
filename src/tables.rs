//! Tables 1 and 2 of the paper laid out as the paper does, from a result document: shared by
//! `ttt analyze --tables` (text) and the dashboard (HTML), so both show the same rows.

use ttt_core::analysis::AnalysisResult;
use ttt_core::analysis::document::{Row, RowKey};

/// One of the paper's two tables.
#[derive(Debug, Clone, PartialEq)]
pub struct PaperTable {
    /// "Table 1: spin amplitude ratios", …
    pub title: &'static str,
    /// `amplitude` or `angle`: the document's table.
    pub table: &'static str,
    /// Decimals the paper prints.
    pub digits: usize,
    /// The rows, in the document's order.
    pub lines: Vec<TableLine>,
    /// The document's notes on this table (rows left out, and why).
    pub notes: Vec<String>,
}

/// One printed row.
#[derive(Debug, Clone, PartialEq)]
pub struct TableLine {
    /// The first row of one of the paper's blocks (one per redshift, then NB/NB, then the
    /// method comparisons), after the first block.
    pub starts_block: bool,
    /// The comparison, with `×100` where the values are scaled as the paper does.
    pub comparison: String,
    /// The method.
    pub method: String,
    /// The redshift, or the redshift pair of an NB/NB row.
    pub z: String,
    /// The stopping rule (`none`: grown until the snapshot), `-` where no growth is involved
    /// (the IC time, NB/NB, TTT/TTT).
    pub stop: String,
    /// The paper's figure showing the row's histogram, `-` if none.
    pub figure: String,
    /// Mean, the 2.5, 15.9, 50, 84.1 and 97.5 percentiles, and the scatter (already scaled).
    pub values: [f64; 7],
}

/// The column headings after the row's labels.
pub const VALUE_HEADINGS: [&str; 7] = ["Mean", "2.5%", "15.9%", "50%", "84.1%", "97.5%", "Scatter"];

/// Tables 1 and 2, with the NB/NB row between the ICs and the selection snapshot ×100 as in
/// the paper.
pub fn paper_tables(result: &AnalysisResult) -> [PaperTable; 2] {
    let ic_z = result
        .snapshots
        .iter()
        .find(|s| s.role == "ic")
        .map_or(f64::NAN, |s| s.z);
    let grows =
        |key: &RowKey| matches!(key.comparison.as_str(), "TTT/NB" | "ZA/NB") && key.z != ic_z;
    let build = |title, table, rows: &[Row], digits, notes: &[String]| {
        let mut last_group = String::new();
        let lines = rows
            .iter()
            .map(|row| {
                let (key, sum) = (&row.key, &row.summary);
                let group = match key.comparison.as_str() {
                    "NB/NB" | "TTT/TTT" => key.comparison.clone(),
                    _ => key.z.to_string(),
                };
                let starts_block = !last_group.is_empty() && group != last_group;
                last_group = group;
                let times100 = table == "amplitude" && key.comparison == "NB/NB" && key.z == ic_z;
                let scale = if times100 { 100.0 } else { 1.0 };
                TableLine {
                    starts_block,
                    comparison: if times100 {
                        format!("{} ×100", key.comparison)
                    } else {
                        key.comparison.clone()
                    },
                    method: key.method.clone(),
                    z: key.z_pair.clone().unwrap_or_else(|| key.z.to_string()),
                    stop: if grows(key) {
                        key.stopping.clone()
                    } else {
                        "-".into()
                    },
                    figure: figure(result, table, row),
                    values: [
                        sum.mean,
                        sum.p2_5,
                        sum.p15_9,
                        sum.p50,
                        sum.p84_1,
                        sum.p97_5,
                        sum.scatter,
                    ]
                    .map(|v| v * scale),
                }
            })
            .collect();
        PaperTable {
            title,
            table,
            digits,
            lines,
            notes: notes.to_vec(),
        }
    };
    [
        build(
            "Table 1: spin amplitude ratios",
            "amplitude",
            &result.tables.amplitude,
            2,
            &[],
        ),
        build(
            "Table 2: angles between spins (degrees)",
            "angle",
            &result.tables.angle,
            1,
            &result.tables.notes,
        ),
    ]
}

/// The paper's figure for a row, from the histograms' tags.
fn figure(result: &AnalysisResult, table: &str, row: &Row) -> String {
    result
        .histograms
        .iter()
        .find(|h| h.table == table && h.key == row.key)
        .and_then(|h| h.figure.clone())
        .unwrap_or_else(|| "-".into())
}
