//! A result's tables and per-halo records as flat columns, for CSV and HDF5. The result
//! routes and `ttt analyze --haloes-csv/--haloes-hdf5` both write through here, so a column
//! has one name everywhere: the document's field path joined by `/` (`x/z0`,
//! `ratio_select/tophat/t_ta`), with `_x`, `_y`, `_z` after a 3-vector's name in CSV (HDF5
//! keeps it as one N×3 dataset at that path).

use serde_json::{Map, Value};
use ttt_core::analysis::document::HALO_FIELDS;

/// What one column holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// Whole numbers in every record that has it.
    Integer,
    /// Any other number (or null).
    Number,
    /// Three numbers.
    Vector,
    /// Text (table keys: `comparison`, `method`, …).
    Text,
    /// Null in every record seen so far.
    Null,
}

/// A leaf of the records: its path and kind.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Column {
    path: Vec<String>,
    kind: Kind,
}

impl Column {
    fn name(&self) -> String {
        self.path.join("/")
    }
}

fn is_vector(v: &Value) -> bool {
    v.as_array()
        .is_some_and(|a| a.len() == 3 && a.iter().all(|x| x.is_number() || x.is_null()))
}

fn leaf_kind(v: &Value) -> Option<Kind> {
    match v {
        Value::Number(n) if n.is_i64() || n.is_u64() => Some(Kind::Integer),
        Value::Number(_) => Some(Kind::Number),
        Value::String(_) | Value::Bool(_) => Some(Kind::Text),
        _ if is_vector(v) => Some(Kind::Vector),
        _ => None,
    }
}

/// The fields of a table row, in the document's order.
pub const TABLE_ROW_ORDER: &[&str] = &[
    "comparison",
    "method",
    "z",
    "z_pair",
    "stopping",
    "n",
    "mean",
    "p2_5",
    "p15_9",
    "p50",
    "p84_1",
    "p97_5",
    "scatter",
];

/// The fields of a correlation bin's record, in the document's order.
pub const CORRELATION_ORDER: &[&str] = &[
    "selection",
    "variant",
    "spins",
    "positions",
    "r_min",
    "r_max",
    "r",
    "pairs",
    "eta",
    "eta_error",
    "eta2",
    "eta2_error",
];

/// The fields of a histogram bin's record.
pub const HISTOGRAM_ORDER: &[&str] = &["lo", "hi", "count", "random"];

/// The fields of an evolution point, first the ones that say which snapshot it is.
pub const EVOLUTION_ORDER: &[&str] = &["label", "z", "t_over_t_select"];

/// The fields of an unbinding size bin.
pub const UNBINDING_ORDER: &[&str] = &["n_min", "n_max", "n_haloes", "mean_removed_fraction"];

/// The document's halo fields, in its order.
pub fn halo_order() -> Vec<&'static str> {
    HALO_FIELDS.iter().map(|f| f.name).collect()
}

/// The columns of `records`: those under the top-level keys of `first` in that order, then
/// the others in the order of first appearance; a column is an integer one only if every
/// value it has is whole.
fn columns(records: &[Value], first: &[&str]) -> Vec<Column> {
    let mut out = columns_as_found(records);
    // Stable: within one key, its columns keep the order they were found in.
    out.sort_by_key(|c| {
        first
            .iter()
            .position(|k| c.path.first().is_some_and(|p| p == k))
            .unwrap_or(first.len())
    });
    out
}

fn columns_as_found(records: &[Value]) -> Vec<Column> {
    fn walk(v: &Map<String, Value>, prefix: &mut Vec<String>, out: &mut Vec<Column>) {
        for (k, x) in v {
            prefix.push(k.clone());
            match (x, leaf_kind(x)) {
                (Value::Object(o), _) => walk(o, prefix, out),
                (_, kind) => {
                    let found = out.iter_mut().find(|c| c.path == *prefix);
                    match (found, kind) {
                        (Some(c), Some(Kind::Number)) if c.kind == Kind::Integer => {
                            c.kind = Kind::Number;
                        }
                        (Some(c), Some(k)) if c.kind == Kind::Null => c.kind = k,
                        (Some(_), _) => {}
                        (None, Some(kind)) => out.push(Column {
                            path: prefix.clone(),
                            kind,
                        }),
                        (None, None) if x.is_null() => out.push(Column {
                            path: prefix.clone(),
                            kind: Kind::Null,
                        }),
                        (None, None) => {}
                    }
                }
            }
            prefix.pop();
        }
    }
    let mut out = Vec::new();
    for r in records {
        if let Value::Object(o) = r {
            walk(o, &mut Vec::new(), &mut out);
        }
    }
    out
}

fn lookup<'a>(record: &'a Value, path: &[String]) -> &'a Value {
    path.iter()
        .fold(record, |v, k| v.get(k).unwrap_or(&Value::Null))
}

/// One CSV field: numbers as the document writes them (shortest round trip), null as empty,
/// text quoted when it must be (RFC 4180).
fn field(v: &Value) -> String {
    match v {
        Value::Null => String::new(),
        Value::Number(n) => n.to_string(),
        Value::Bool(b) => b.to_string(),
        Value::String(s) => quoted(s),
        other => quoted(&other.to_string()),
    }
}

fn quoted(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `records` (JSON objects) as CSV: a header line, then one line per record. Nested objects
/// become `/`-joined columns, 3-vectors three columns `_x`, `_y`, `_z`, and a value a record
/// lacks an empty field.
pub fn records_csv(records: &[Value], first: &[&str]) -> String {
    let columns = columns(records, first);
    let mut out = String::new();
    let header: Vec<String> = columns
        .iter()
        .flat_map(|c| match c.kind {
            Kind::Vector => ["x", "y", "z"]
                .iter()
                .map(|a| quoted(&format!("{}_{a}", c.name())))
                .collect::<Vec<_>>(),
            _ => vec![quoted(&c.name())],
        })
        .collect();
    out.push_str(&header.join(","));
    out.push_str("\r\n");
    for r in records {
        let mut fields = Vec::with_capacity(header.len());
        for c in &columns {
            let v = lookup(r, &c.path);
            match c.kind {
                Kind::Vector => {
                    for k in 0..3 {
                        fields.push(field(v.get(k).unwrap_or(&Value::Null)));
                    }
                }
                _ => fields.push(field(v)),
            }
        }
        out.push_str(&fields.join(","));
        out.push_str("\r\n");
    }
    out
}

/// Rows of another structure flattened to records: each element of `rows`, with the fields of
/// `context` (e.g. the set and variant a correlation bin belongs to) in front.
pub fn with_context(context: &[(&str, Value)], rows: &[Value]) -> Vec<Value> {
    rows.iter()
        .map(|row| {
            let mut o = Map::new();
            for (k, v) in context {
                o.insert((*k).to_string(), v.clone());
            }
            if let Value::Object(fields) = row {
                for (k, v) in fields {
                    o.insert(k.clone(), v.clone());
                }
            }
            Value::Object(o)
        })
        .collect()
}

/// The bins of `/correlations` as one record per bin, after the set's selection and the
/// variant's name, spins and positions.
pub fn correlation_records(correlations: &Value) -> Vec<Value> {
    let mut out = Vec::new();
    for set in correlations["sets"].as_array().into_iter().flatten() {
        for v in set["variants"].as_array().into_iter().flatten() {
            let context = [
                ("selection", set["selection"].clone()),
                ("variant", v["name"].clone()),
                ("spins", v["spins"].clone()),
                ("positions", v["positions"].clone()),
            ];
            let bins = v["bins"].as_array().map_or(&[][..], Vec::as_slice);
            out.extend(with_context(&context, bins));
        }
    }
    out
}

/// A histogram as one record per bin (`lo`, `hi`, `count`, and for angles `random`, the count
/// expected of random orientations), with the values below the first edge and above the
/// last as open bins at either end.
pub fn histogram_records(h: &Value) -> Vec<Value> {
    let edges: Vec<f64> = h["edges"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(Value::as_f64)
        .collect();
    let counts = h["counts"].as_array().map_or(&[][..], Vec::as_slice);
    let random = h["random"].as_array();
    let mut out = vec![
        serde_json::json!({"lo": null, "hi": edges.first(), "count": h["below"], "random": null}),
    ];
    for (i, c) in counts.iter().enumerate() {
        out.push(serde_json::json!({
            "lo": edges.get(i),
            "hi": edges.get(i + 1),
            "count": c,
            "random": random.and_then(|r| r.get(i)),
        }));
    }
    out.push(
        serde_json::json!({"lo": edges.last(), "hi": null, "count": h["above"], "random": null}),
    );
    out
}

/// The root attributes of a halo file made from result document `doc` (of job `job`): what
/// it was made from, so that a file read years later still says so.
pub fn document_attributes(doc: &Value, job: Option<i64>) -> Vec<(&'static str, String)> {
    let mut out = vec![
        ("format_version", doc["format_version"].to_string()),
        (
            "code_version",
            doc["provenance"]["code_version"]
                .as_str()
                .unwrap_or("")
                .to_string(),
        ),
        ("spec", doc["provenance"]["spec"].to_string()),
        (
            "conventions",
            "Columns as the result document's haloes[] names them; vectors N×3; NaN where a \
             halo has no value. Spins about the centre of mass, x comoving, v peculiar."
                .to_string(),
        ),
    ];
    if let Some(job) = job {
        out.push(("job", job.to_string()));
    }
    out
}

/// An attribute value of a halo column: its unit and description from [`HALO_FIELDS`].
fn halo_field(path: &[String]) -> Option<&'static ttt_core::analysis::document::HaloField> {
    let top = path.first()?;
    HALO_FIELDS.iter().find(|f| f.name == top)
}

/// The per-halo records as an HDF5 file: one dataset per column at its path (groups for the
/// document's nested keys), 3-vectors as N×3, integers as int64, other numbers as float64
/// with NaN where a record has no value; every dataset has `units` and `description`
/// attributes, and the file's root `attributes` says what it was made from.
///
/// # Errors
/// When the HDF5 writer refuses a name or the file cannot be laid out.
pub fn haloes_hdf5(
    records: &[Value],
    root_attributes: &[(&str, String)],
) -> anyhow::Result<Vec<u8>> {
    use hdf5_pure::{AttrValue, FileBuilder};
    let columns = columns(records, &halo_order());
    let n = records.len() as u64;
    let mut file = FileBuilder::new();
    for (k, v) in root_attributes {
        file.set_attr(k, AttrValue::String(v.clone()));
    }
    file.set_attr("n_haloes", AttrValue::I64(i64::try_from(n)?));
    // Groups are built inside out: every column's datasets under its parents' names.
    let mut tree = Node::default();
    for c in &columns {
        let mut node = &mut tree;
        for part in &c.path[..c.path.len() - 1] {
            node = node.children.entry(part.clone()).or_default();
        }
        node.datasets.push(c.clone());
    }
    tree.write_root(&mut file, records, n)?;
    Ok(file.finish()?)
}

/// A group of the HDF5 layout: its datasets and subgroups, by name in order.
#[derive(Default)]
struct Node {
    datasets: Vec<Column>,
    children: std::collections::BTreeMap<String, Node>,
}

/// A column's data, in one of the writer's element types.
enum Data {
    Int(Vec<i64>),
    Float(Vec<f64>),
    Text(Vec<String>),
}

fn column_data(c: &Column, records: &[Value]) -> Data {
    let values = records.iter().map(|r| lookup(r, &c.path));
    match c.kind {
        Kind::Integer => Data::Int(values.map(|v| v.as_i64().unwrap_or(-1)).collect()),
        Kind::Number => Data::Float(values.map(|v| v.as_f64().unwrap_or(f64::NAN)).collect()),
        Kind::Vector => Data::Float(
            values
                .flat_map(|v| {
                    (0..3).map(move |k| v.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN))
                })
                .collect(),
        ),
        // A column that is null in every record is a float column of NaN.
        Kind::Null => Data::Float(vec![f64::NAN; records.len()]),
        Kind::Text => Data::Text(
            values
                .map(|v| v.as_str().map_or_else(|| v.to_string(), str::to_string))
                .collect(),
        ),
    }
}

macro_rules! fill_dataset {
    ($builder:expr, $c:expr, $records:expr, $n:expr) => {{
        let c: &Column = $c;
        let ds = $builder.create_dataset(c.path.last().map_or("", String::as_str));
        match column_data(c, $records) {
            Data::Int(v) => {
                ds.with_i64_data(&v);
            }
            Data::Float(v) => {
                ds.with_f64_data(&v);
            }
            Data::Text(v) => {
                let refs: Vec<&str> = v.iter().map(String::as_str).collect();
                ds.with_vlen_strings(&refs);
            }
        }
        if c.kind == Kind::Vector {
            ds.with_shape(&[$n, 3]);
        }
        if let Some(f) = halo_field(&c.path) {
            ds.set_attr("units", hdf5_pure::AttrValue::String(f.unit.into()));
            ds.set_attr(
                "description",
                hdf5_pure::AttrValue::String(f.description.into()),
            );
        }
    }};
}

impl Node {
    fn write_root(
        &self,
        file: &mut hdf5_pure::FileBuilder,
        records: &[Value],
        n: u64,
    ) -> anyhow::Result<()> {
        for c in &self.datasets {
            fill_dataset!(file, c, records, n);
        }
        for (name, child) in &self.children {
            let mut g = file.create_group(name);
            child.write_into(&mut g, std::slice::from_ref(name), records, n)?;
            file.add_group(g.finish());
        }
        Ok(())
    }

    fn write_into(
        &self,
        group: &mut hdf5_pure::GroupBuilder,
        path: &[String],
        records: &[Value],
        n: u64,
    ) -> anyhow::Result<()> {
        if let Some(f) = halo_field(path)
            && path.len() == 1
        {
            group.set_attr("units", hdf5_pure::AttrValue::String(f.unit.into()));
            group.set_attr(
                "description",
                hdf5_pure::AttrValue::String(f.description.into()),
            );
        }
        for c in &self.datasets {
            fill_dataset!(group, c, records, n);
        }
        for (name, child) in &self.children {
            let mut g = group.create_group(name);
            let mut p = path.to_vec();
            p.push(name.clone());
            child.write_into(&mut g, &p, records, n)?;
            group.add_group(g.finish());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn nested_records_flatten_to_path_columns_with_vector_components() {
        let records = vec![
            json!({"mass": 2.5, "id": 0, "x": {"z0": [1.0, 2.0, 3.0]}, "r": {"a": {"t": 0.5}}, "s": "a,b"}),
            json!({"id": 1, "mass": 3, "x": {"z0": [4.0, 5.0, 6.5]}, "r": {"a": {}}, "s": "c\"d"}),
        ];
        let csv = records_csv(&records, &["id", "mass"]);
        let lines: Vec<&str> = csv.split("\r\n").collect();
        // serde_json's maps are sorted: `first` puts id and mass in front, the rest follow.
        assert_eq!(lines[0], "id,mass,r/a/t,s,x/z0_x,x/z0_y,x/z0_z");
        assert_eq!(lines[1], "0,2.5,0.5,\"a,b\",1.0,2.0,3.0");
        assert_eq!(lines[2], "1,3,,\"c\"\"d\",4.0,5.0,6.5");
        assert_eq!(lines[3], "");
        assert_eq!(lines.len(), 4);
    }

    #[test]
    fn a_column_is_whole_only_if_every_value_is() {
        let cols = columns(
            &[json!({"a": 1, "b": null}), json!({"a": 1.5, "b": 2})],
            &[],
        );
        assert_eq!(cols[0].kind, Kind::Number);
        assert_eq!(cols[1].kind, Kind::Integer);
    }

    #[test]
    fn histogram_bins_keep_every_halo() {
        let h = json!({"edges": [0.0, 5.0, 10.0], "counts": [2, 3], "below": 1, "above": 4, "random": [1.5, 2.5]});
        let rows = histogram_records(&h);
        let total: i64 = rows.iter().map(|r| r["count"].as_i64().unwrap()).sum();
        assert_eq!(total, 10);
        assert_eq!(
            rows[1],
            json!({"lo": 0.0, "hi": 5.0, "count": 2, "random": 1.5})
        );
        assert_eq!(rows[3]["lo"], 10.0);
        assert!(rows[3]["hi"].is_null());
    }
}
