//! The tables and per-halo records as CSV and HDF5, from the service and from `ttt analyze`,
//! checked value by value against the result document they are drawn from; the 406 of an
//! `Accept` no route can answer; and the one vocabulary of the document, its OpenAPI schema
//! and `ttt haloes`.

use std::path::Path;

use serde_json::Value;
use ttt_core::analysis::document::HALO_FIELDS;

use crate::common::{Client, Reply, contract, fixture, ttt};

/// `GET path` with `Accept: accept`.
fn get_accepting(client: &Client, base: &str, path: &str, token: &str, accept: &str) -> Reply {
    let response = client
        .agent
        .get(format!("{base}{path}"))
        .header("Authorization", format!("Bearer {token}"))
        .header("Accept", accept)
        .call();
    let reply = Client::reply(response);
    contract::check("GET", path, reply.status, &reply.content_type, &reply.body);
    reply
}

/// The lines of a CSV without quoted fields (the numeric tables), split into fields.
fn csv_rows(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    assert!(text.ends_with("\r\n"), "lines end in CRLF");
    let mut lines = text.lines().map(|l| {
        l.trim_end_matches('\r')
            .split(',')
            .map(str::to_string)
            .collect::<Vec<_>>()
    });
    let header = lines.next().expect("a header line");
    let rows: Vec<Vec<String>> = lines.collect();
    for r in &rows {
        assert_eq!(r.len(), header.len(), "{r:?}");
    }
    (header, rows)
}

/// The document's value under a CSV column name: `/`-joined keys, with `_x`/`_y`/`_z` picking
/// a vector's component.
fn value_of<'a>(record: &'a Value, column: &str) -> &'a Value {
    let at = |path: &str| {
        path.split('/')
            .try_fold(record, |v, k| v.get(k))
            .unwrap_or(&Value::Null)
    };
    for (suffix, k) in [("_x", 0), ("_y", 1), ("_z", 2)] {
        if let Some(base) = column.strip_suffix(suffix)
            && let Some(vector) = at(base).as_array()
        {
            return &vector[k];
        }
    }
    at(column)
}

/// A field of the CSV is the document's value: the same number (written to round-trip), or
/// empty where the document has none.
fn assert_field(field: &str, want: &Value, what: &str) {
    match want {
        Value::Null => assert_eq!(field, "", "{what}"),
        Value::Number(n) if n.is_i64() || n.is_u64() => {
            assert_eq!(field, n.to_string(), "{what}");
        }
        Value::Number(n) => {
            let got: f64 = field
                .parse()
                .unwrap_or_else(|e| panic!("{what}: {field:?}: {e}"));
            assert_eq!(got.to_bits(), n.as_f64().unwrap().to_bits(), "{what}");
        }
        Value::String(s) => assert_eq!(field, s, "{what}"),
        other => panic!("{what}: a leaf cannot be {other}"),
    }
}

/// The leaves of a record, vectors counted as three.
fn leaves(v: &Value) -> usize {
    match v {
        Value::Object(o) => o.values().map(leaves).sum(),
        Value::Array(a) if a.len() == 3 => 3,
        _ => 1,
    }
}

/// Every CSV and HDF5 form of job `id`'s result against its document; `dir` holds the
/// `haloes.csv` and `haloes.hdf5` that `ttt analyze` wrote of the same analysis.
pub(crate) fn check_result_tables(client: &Client, base: &str, token: &str, id: i64, dir: &Path) {
    let doc = client
        .get(&format!("/v1/jobs/{id}/result"), Some(token))
        .json();
    let haloes = doc["haloes"].as_array().unwrap();

    // The records: the same CSV by Accept and by query, and from ttt analyze.
    let path = format!("/v1/jobs/{id}/haloes");
    let by_accept = get_accepting(client, base, &path, token, "text/csv");
    assert_eq!(by_accept.status, 200, "{}", by_accept.body);
    assert!(
        by_accept.content_type.starts_with("text/csv"),
        "{by_accept:?}"
    );
    let by_query = client.get(&format!("{path}?format=csv"), Some(token));
    assert_eq!(by_query.body, by_accept.body);
    let cli = std::fs::read_to_string(dir.join("haloes.csv")).unwrap();
    assert!(
        cli == by_query.body,
        "ttt analyze's CSV differs from the service's"
    );
    let (header, rows) = csv_rows(&by_query.body);
    assert_eq!(rows.len(), haloes.len());
    assert_eq!(header.len(), leaves(&haloes[0]), "{header:?}");
    for (h, row) in haloes.iter().zip(&rows) {
        for (column, field) in header.iter().zip(row) {
            assert_field(
                field,
                value_of(h, column),
                &format!("halo {} {column}", h["id"]),
            );
        }
    }
    for column in [
        "id",
        "mass",
        "x/z0_x",
        "l_true/z50_z",
        "ratio_select/tophat/t_ta",
    ] {
        assert!(header.iter().any(|c| c == column), "{column}: {header:?}");
    }
    // The cuts apply; an Accept preferring CSV gets it.
    let big = get_accepting(
        client,
        base,
        &format!("{path}?min_particles=200"),
        token,
        "application/json;q=0.5, text/csv",
    );
    let n_big = haloes
        .iter()
        .filter(|h| h["n_bound"].as_u64().unwrap() >= 200)
        .count();
    assert_eq!(csv_rows(&big.body).1.len(), n_big);

    // HDF5: one dataset per column, vectors N×3, units as attributes; the CLI's the same.
    let reply = client
        .agent
        .get(format!("{base}/v1/jobs/{id}/haloes.hdf5"))
        .header("Authorization", format!("Bearer {token}"))
        .call()
        .unwrap();
    assert_eq!(reply.status(), 200);
    assert_eq!(
        reply.headers()["content-type"].to_str().unwrap(),
        "application/x-hdf5"
    );
    let bytes = reply.into_body().read_to_vec().unwrap();
    let cli = std::fs::read(dir.join("haloes.hdf5")).unwrap();
    for (what, bytes) in [("service", bytes), ("ttt analyze", cli)] {
        let file = hdf5_pure::File::from_bytes(bytes).unwrap_or_else(|e| panic!("{what}: {e}"));
        let ids = file.dataset("id").unwrap().read_i64().unwrap();
        let want: Vec<i64> = haloes.iter().map(|h| h["id"].as_i64().unwrap()).collect();
        assert_eq!(ids, want, "{what}");
        let mass = file.dataset("mass").unwrap();
        let want: Vec<f64> = haloes.iter().map(|h| h["mass"].as_f64().unwrap()).collect();
        assert_eq!(mass.read_f64().unwrap(), want, "{what}");
        match mass.attrs().unwrap().get("units") {
            Some(hdf5_pure::AttrValue::String(u)) => assert_eq!(u, "M☉/h", "{what}"),
            other => panic!("{what}: mass units {other:?}"),
        }
        let x = file.dataset("x/z0").unwrap();
        assert_eq!(x.shape().unwrap(), [haloes.len() as u64, 3], "{what}");
        let want: Vec<f64> = haloes
            .iter()
            .flat_map(|h| (0..3).map(move |k| h["x"]["z0"][k].as_f64().unwrap()))
            .collect();
        assert_eq!(x.read_f64().unwrap(), want, "{what}");
        let ratio = file.dataset("ratio_select/tophat/t_ta").unwrap();
        let want: Vec<f64> = haloes
            .iter()
            .map(|h| {
                h["ratio_select"]["tophat"]["t_ta"]
                    .as_f64()
                    .unwrap_or(f64::NAN)
            })
            .collect();
        let got = ratio.read_f64().unwrap();
        assert!(
            got.iter()
                .zip(&want)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{what}"
        );
    }

    // The tables, by query and by Accept alike, row for row.
    for table in ["amplitude", "angle"] {
        let path = format!("/v1/jobs/{id}/tables/{table}");
        let csv = client.get(&format!("{path}?format=csv"), Some(token));
        assert_eq!(
            get_accepting(client, base, &path, token, "text/csv").body,
            csv.body
        );
        let (header, rows) = csv_rows(&csv.body);
        assert_eq!(
            header[..6],
            ["comparison", "method", "z", "z_pair", "stopping", "n"]
        );
        let json = doc["tables"][table].as_array().unwrap();
        assert_eq!(rows.len(), json.len());
        for (want, row) in json.iter().zip(&rows) {
            for (column, field) in header.iter().zip(row) {
                assert_field(field, &want[column.as_str()], &format!("{table} {column}"));
            }
            assert_ne!(want["stopping"], Value::Null, "stopping is none or a rule");
        }
    }
    // Table 2 gives each angle once, with the note saying why.
    let angle = doc["tables"]["angle"].as_array().unwrap();
    assert!(angle.iter().all(|r| r["stopping"] == "none"), "{angle:?}");
    assert!(
        doc["tables"]["amplitude"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["stopping"] == "t_ta")
    );
    assert!(
        doc["tables"]["notes"][0]
            .as_str()
            .unwrap()
            .contains("do not depend on the stopping rule")
    );

    // A histogram's bins hold every halo of its row; the correlations one line per bin.
    let (header, rows) = csv_rows(
        &client
            .get(
                &format!("/v1/jobs/{id}/histograms/amplitude:0?format=csv"),
                Some(token),
            )
            .body,
    );
    assert_eq!(header, ["lo", "hi", "count", "random"]);
    let total: u64 = rows.iter().map(|r| r[2].parse::<u64>().unwrap()).sum();
    assert_eq!(total, doc["tables"]["amplitude"][0]["n"].as_u64().unwrap());
    let (header, rows) = csv_rows(
        &client
            .get(
                &format!("/v1/jobs/{id}/correlations?variant=true_ic&statistic=eta2&format=csv"),
                Some(token),
            )
            .body,
    );
    let bins: usize = doc["correlations"]["sets"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| s["variants"].as_array().unwrap())
        .filter(|v| v["name"] == "true_ic")
        .map(|v| v["bins"].as_array().unwrap().len())
        .sum();
    assert_eq!(rows.len(), bins);
    assert!(header.contains(&"eta2".to_string()) && !header.contains(&"eta".to_string()));
    assert_eq!(header[..2], ["selection", "variant"]);
    let points = doc["evolution"]["points"].as_array().unwrap().len();
    let evolution = client.get(&format!("/v1/jobs/{id}/evolution?format=csv"), Some(token));
    assert_eq!(csv_rows(&evolution.body).1.len(), points);
    let unbinding = client.get(&format!("/v1/jobs/{id}/unbinding?format=csv"), Some(token));
    let (header, _) = csv_rows(&unbinding.body);
    assert_eq!(
        header,
        ["n_min", "n_max", "n_haloes", "mean_removed_fraction"]
    );

    // What cannot be produced is a 406, never another type with 200; an unknown format a 400.
    for (path, accept) in [
        (format!("/v1/jobs/{id}/tables/amplitude"), "image/png"),
        (format!("/v1/jobs/{id}/subsamples"), "text/csv"),
        (format!("/v1/jobs/{id}/result"), "text/csv"),
        (
            format!("/v1/jobs/{id}/haloes?format=csv"),
            "application/json",
        ),
        (
            format!("/v1/jobs/{id}/tables/angle"),
            "text/csv;q=0, application/json;q=0",
        ),
        ("/v1/simulations".to_string(), "text/csv"),
    ] {
        let reply = get_accepting(client, base, &path, token, accept);
        let p = reply.problem(406);
        assert!(
            p["detail"].as_str().unwrap().contains("Accept"),
            "{path}: {p}"
        );
    }
    client
        .get(&format!("/v1/jobs/{id}/models?format=csv"), Some(token))
        .problem(406);
    client
        .get(
            &format!("/v1/jobs/{id}/tables/amplitude?format=xml"),
            Some(token),
        )
        .problem(400);
    // A change is refused before it is made, not answered 406 after.
    let before = client.get("/v1/simulations", Some(token)).json()["items"]
        .as_array()
        .unwrap()
        .len();
    let response = client
        .agent
        .post(format!("{base}/v1/simulations"))
        .header("Authorization", format!("Bearer {token}"))
        .header("Accept", "text/csv")
        .header("Content-Type", "application/json")
        .send(r#"{"name": "never made"}"#);
    Client::reply(response).problem(406);
    let after = client.get("/v1/simulations", Some(token)).json()["items"]
        .as_array()
        .unwrap()
        .len();
    assert_eq!(before, after);
}

#[test]
fn every_record_field_is_in_the_schema_with_its_unit() {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json"))
            .unwrap();
    let api: Value = serde_json::from_str(&text).unwrap();
    let halo = &api["components"]["schemas"]["Halo"]["properties"];
    let described: Vec<&String> = halo.as_object().unwrap().keys().collect();
    for f in HALO_FIELDS {
        let description = halo[f.name]["description"]
            .as_str()
            .unwrap_or_else(|| panic!("Halo.{} has no description", f.name));
        assert!(
            description.contains(f.unit),
            "Halo.{}: {description:?} lacks {:?}",
            f.name,
            f.unit
        );
    }
    assert_eq!(described.len(), HALO_FIELDS.len(), "{described:?}");
}

#[test]
fn ttt_haloes_and_the_result_document_name_the_same_quantities_alike() {
    let dir = tempfile::tempdir().unwrap();
    let labels = ["z50", "z3", "z1.2", "z0.6", "z0.2", "z0"];
    let out = dir.path().join("doc.json");
    let spec = dir.path().join("spec.json");
    std::fs::write(&spec, r#"{"haloes": {"softening": 0.011}}"#).unwrap();
    let mut analyze = ttt();
    analyze.args(["analyze", "--spec"]).arg(&spec);
    for (i, label) in labels.iter().enumerate() {
        analyze.arg("--snapshot").arg(format!(
            "{label}={}",
            fixture(&format!("format1/snapshot_00{i}")).display()
        ));
    }
    let status = analyze.arg("--out").arg(&out).status().unwrap();
    assert!(status.success());
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    // Every field of a record is one of the documented ones, and the other way round.
    let record = doc["haloes"][0].as_object().unwrap();
    let mut names: Vec<&str> = HALO_FIELDS.iter().map(|f| f.name).collect();
    names.sort_unstable();
    let mut keys: Vec<&str> = record.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(keys, names);

    let output = ttt()
        .arg("haloes")
        .arg(fixture("format1/snapshot_005"))
        .args(["--softening", "0.011"])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let found: Value = serde_json::from_slice(&output.stdout).unwrap();
    let found = found["haloes"].as_array().unwrap();
    assert_eq!(found.len(), doc["haloes"].as_array().unwrap().len());
    let close = |a: &Value, b: &Value| {
        (0..3).all(|k| {
            let (a, b) = (a[k].as_f64().unwrap(), b[k].as_f64().unwrap());
            (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-30)
        })
    };
    for h in doc["haloes"].as_array().unwrap() {
        let f = found
            .iter()
            .find(|f| f["id"] == h["id"])
            .unwrap_or_else(|| panic!("halo {} not found by ttt haloes", h["id"]));
        for key in ["n_fof", "n_bound", "mass"] {
            assert_eq!(f[key], h[key], "halo {} {key}", h["id"]);
        }
        assert!(close(&f["x"], &h["x"]["z0"]), "halo {} x", h["id"]);
        assert!(
            close(&f["l_true"], &h["l_true"]["z0"]),
            "halo {} l_true",
            h["id"]
        );
    }
    // Its CSV names the columns as its JSON does.
    let csv = ttt()
        .arg("haloes")
        .arg(fixture("format1/snapshot_005"))
        .args(["--softening", "0.011", "--format", "csv"])
        .output()
        .unwrap();
    let text = String::from_utf8(csv.stdout).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        header.starts_with("snapshot,id,n_fof,n_bound,mass,x_x,x_y,x_z,v_x,v_y,v_z,l_true_x"),
        "{header}"
    );
}
