//! The `ttt` binary end to end: synth writes a reproducible universe that inspect reads, and
//! inspect reads the real GADGET-4 files of both formats.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{fixture, ttt};
use serde_json::Value;

use crate::common::bad_values;

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("ttt runs");
    assert!(
        out.status.success(),
        "ttt failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn synth_small(dir: &Path, extra: &[&str]) {
    run_ok(
        ttt()
            .args(["synth", "--grid", "16", "--box", "5.284375", "--dir"])
            .arg(dir)
            .args(extra),
    );
}

#[test]
fn synth_is_byte_reproducible_and_inspect_reads_it() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    synth_small(&a, &[]);
    synth_small(&b, &[]);
    let names: Vec<String> = (0..6).map(|i| format!("snapshot_{i:03}")).collect();
    for name in names.iter().map(String::as_str).chain(["manifest.json"]) {
        let x = std::fs::read(a.join(name)).unwrap();
        let y = std::fs::read(b.join(name)).unwrap();
        assert!(x == y, "{name} differs between two runs with the same seed");
    }
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["outputs"].as_array().unwrap().len(), 6);
    assert_eq!(manifest["ids"]["first_id"], 1);

    let paths: Vec<PathBuf> = names.iter().map(|n| a.join(n)).collect();
    let out = run_ok(ttt().arg("inspect").args(&paths));
    let v: Value = serde_json::from_str(&out).unwrap();
    let arr = v.as_array().expect("an array for several files");
    assert_eq!(arr.len(), 6);
    let expect_z = [50.0, 3.0, 1.2, 0.6, 0.2, 0.0];
    for (s, z) in arr.iter().zip(expect_z) {
        assert_eq!(s["format"], 1);
        assert_eq!(s["endianness"], "little");
        assert_eq!(s["npart"][1], 4096);
        assert!((s["redshift"].as_f64().unwrap() - z).abs() < 1e-9);
        assert!((s["box_mpc_h"].as_f64().unwrap() - 5.284375).abs() < 1e-6);
        assert_eq!(s["id_min"], 1);
        assert_eq!(s["id_max"], 4096);
    }
    assert!(
        arr[0]["lattice"].is_object(),
        "the IC snapshot is a displaced lattice"
    );

    // A different seed gives a different universe.
    let c = tmp.path().join("c");
    synth_small(&c, &["--seed", "7", "--outputs", "50"]);
    assert!(
        std::fs::read(c.join("snapshot_000")).unwrap()
            != std::fs::read(a.join("snapshot_000")).unwrap()
    );
}

#[test]
fn inspect_reads_real_gadget4_files_of_both_formats() {
    let out = run_ok(
        ttt()
            .arg("inspect")
            .arg(fixture("format1/snapshot_000"))
            .arg(fixture("format2/snapshot_005")),
    );
    let v: Value = serde_json::from_str(&out).unwrap();
    let (ic, z0) = (&v[0], &v[1]);
    assert_eq!(ic["format"], 1);
    assert_eq!(z0["format"], 2);
    for s in [ic, z0] {
        for key in [
            "format",
            "endianness",
            "id_bytes",
            "float_bytes",
            "files",
            "npart",
            "redshift",
            "scale_factor",
            "box_mpc_h",
            "omega_m",
            "omega_lambda",
            "h",
            "id_min",
            "id_max",
            "lattice",
        ] {
            assert!(s.get(key).is_some(), "missing key {key}");
        }
        assert_eq!(s["endianness"], "little");
        assert_eq!(s["id_bytes"], 4);
        assert_eq!(s["float_bytes"], 4);
        assert_eq!(s["files"], 1);
        assert_eq!(s["npart"][1], 32768);
        assert!((s["box_mpc_h"].as_f64().unwrap() - 10.56875).abs() < 1e-9);
        assert_eq!(s["omega_m"], 1.0);
        assert_eq!(s["h"], 0.5);
        assert_eq!(s["id_min"], 1);
        assert_eq!(s["id_max"], 32768);
    }
    assert!((ic["redshift"].as_f64().unwrap() - 50.0).abs() < 1e-6);
    assert!(z0["redshift"].as_f64().unwrap().abs() < 1e-9);
}

#[test]
fn synth_writes_big_endian_format_2_that_inspect_detects() {
    let tmp = tempfile::tempdir().unwrap();
    synth_small(
        tmp.path(),
        &["--outputs", "50", "--format", "2", "--endian", "big"],
    );
    let out = run_ok(ttt().arg("inspect").arg(tmp.path().join("snapshot_000")));
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["format"], 2);
    assert_eq!(v["endianness"], "big");
    assert_eq!(v["npart"][1], 4096);
}

#[test]
fn bad_input_gets_a_clear_error_not_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let junk = tmp.path().join("not-a-snapshot");
    std::fs::write(&junk, b"hello, this is not Gadget").unwrap();
    let out = ttt().arg("inspect").arg(&junk).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not-a-snapshot"),
        "error names the file: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");

    let out = ttt()
        .args(["synth", "--grid", "1"])
        .arg("--dir")
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("grid"));
}

#[test]
fn inspect_and_analyze_refuse_impossible_values_naming_the_particle_and_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let files = bad_values::bad_files();
    for bad in &files {
        let path = tmp.path().join(bad.name);
        std::fs::write(&path, &bad.bytes).unwrap();
        let out = ttt().arg("inspect").arg(&path).output().unwrap();
        assert!(!out.status.success(), "{}: inspect succeeded", bad.name);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&bad.message) && err.contains(bad.name),
            "{}: {err}",
            bad.name
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    // The analysis reads its snapshots with the same reader.
    let spec = tmp.path().join("spec.json");
    std::fs::write(&spec, r#"{"haloes": {"softening": 0.011}}"#).unwrap();
    let out = ttt()
        .arg("analyze")
        .arg("--snapshot")
        .arg(format!("z50={}", tmp.path().join(files[0].name).display()))
        .arg("--snapshot")
        .arg(format!("z0={}", fixture("format1/snapshot_005").display()))
        .arg("--spec")
        .arg(&spec)
        .arg("--out")
        .arg(tmp.path().join("result.json"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&files[0].message), "{err}");
}

#[test]
fn inspect_units_and_particle_type_are_selectable() {
    let ic = fixture("format1/snapshot_000");
    let out = run_ok(
        ttt()
            .arg("inspect")
            .arg(&ic)
            .args(["--length-unit", "mpc/h"]),
    );
    let v: Value = serde_json::from_str(&out).unwrap();
    // The same numbers read as Mpc/h make a box a thousand times larger.
    assert!((v["box_mpc_h"].as_f64().unwrap() - 10568.75).abs() < 1e-6);
    assert_eq!(v["particle_type"], 1);

    let out = ttt()
        .arg("inspect")
        .arg(&ic)
        .args(["--particle-type", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no particles of type 0"));

    let out = ttt()
        .arg("inspect")
        .arg(&ic)
        .args(["--length-unit", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("length unit"));
}

#[test]
fn haloes_writes_the_paper_catalogue_of_the_gadget4_run() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("haloes.json");
    run_ok(
        ttt()
            .arg("haloes")
            .arg(fixture("format1/snapshot_005"))
            .args(["--softening", "0.011", "--members", "--out"])
            .arg(&out),
    );
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let haloes = v["haloes"].as_array().unwrap();
    // The reference selection: 21 haloes with 100 < n_bound ≤ 3000, the largest 1088 → 1079.
    assert_eq!(haloes.len(), 21);
    assert_eq!(haloes[0]["n_fof"], 1088);
    assert_eq!(haloes[0]["n_bound"], 1079);
    for h in haloes {
        for key in [
            "id",
            "n_fof",
            "n_bound",
            "mass",
            "x",
            "v",
            "l_true",
            "lambda_prime",
            "members",
        ] {
            assert!(h.get(key).is_some(), "missing {key}");
        }
        assert_eq!(
            h["members"].as_array().unwrap().len() as u64,
            h["n_bound"].as_u64().unwrap()
        );
    }
    assert_eq!(v["summary"]["n_fof_groups"], 80);
    assert_eq!(v["parameters"]["softening_source"], "command line");

    // No unbinding and no cut: every FoF group of ≥ 20, n_bound = n_fof, as GADGET-4 lists them.
    let text = run_ok(
        ttt()
            .arg("haloes")
            .arg(fixture("format1/snapshot_005"))
            .args(["--no-unbind", "--min", "0", "--max", "0"]),
    );
    let v: Value = serde_json::from_str(&text).unwrap();
    let sizes: Vec<u64> = v["haloes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["n_fof"].as_u64().unwrap())
        .collect();
    let gadget: Vec<u64> = std::fs::read_to_string(fixture("fof_grouplen_z0.txt"))
        .unwrap()
        .lines()
        .map(|l| l.trim().parse().unwrap())
        .collect();
    assert_eq!(sizes, gadget);
    assert!(
        v["haloes"][0].get("members").is_none(),
        "members only with --members"
    );

    // CSV: a header and one row per halo.
    let csv = run_ok(
        ttt()
            .arg("haloes")
            .arg(fixture("format1/snapshot_005"))
            .args(["--format", "csv", "--softening", "0.011"]),
    );
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines[0].starts_with("snapshot,id,n_fof,n_bound,mass"));
    assert_eq!(lines.len(), 1 + 21);

    // A bad cut is named.
    let bad = ttt()
        .arg("haloes")
        .arg(fixture("format1/snapshot_005"))
        .args(["--min", "500", "--max", "100"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--max"));
}

fn fixture_snapshots() -> Vec<String> {
    [
        ("z50", "snapshot_000"),
        ("z3", "snapshot_001"),
        ("z1.2", "snapshot_002"),
        ("z0.6", "snapshot_003"),
        ("z0.2", "snapshot_004"),
        ("z0", "snapshot_005"),
    ]
    .iter()
    .flat_map(|(label, file)| {
        [
            "--snapshot".to_string(),
            format!("{label}={}", fixture(&format!("format1/{file}")).display()),
        ]
    })
    .collect()
}

#[test]
fn analyze_writes_the_result_document_and_prints_both_tables() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("result.json");
    let spec = dir.path().join("spec.json");
    std::fs::write(&spec, r#"{"haloes": {"softening": 0.011}}"#).unwrap();
    let printed = run_ok(
        ttt()
            .arg("analyze")
            .args(fixture_snapshots())
            .arg("--spec")
            .arg(&spec)
            .arg("--out")
            .arg(&out)
            .arg("--tables"),
    );
    assert!(
        printed.contains("Table 1: spin amplitude ratios (21 haloes)"),
        "{printed}"
    );
    assert!(
        printed.contains("Table 2: angles between spins"),
        "{printed}"
    );
    assert!(printed.contains("NB/NB ×100"), "{printed}");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(doc["haloes"].as_array().unwrap().len(), 21);
    assert_eq!(doc["provenance"]["inputs"].as_array().unwrap().len(), 6);
    let sha = doc["provenance"]["inputs"][0]["sha256"].as_str().unwrap();
    assert_eq!(sha.len(), 64);
    assert_eq!(doc["provenance"]["spec"]["haloes"]["softening"], 0.011);
    // Gadget files carry no spectrum: the models use the measured one alone.
    assert!(
        printed.contains("Spin–spin correlations, Fig. 11: 21 haloes"),
        "{printed}"
    );
    let models = doc["correlations"]["sets"][0]["models"].as_array().unwrap();
    assert_eq!(models.len(), 1);
    assert_eq!(models[0]["source"], "measured");
    // The same inputs give the same bytes.
    let again = dir.path().join("again.json");
    run_ok(
        ttt()
            .arg("analyze")
            .args(fixture_snapshots())
            .arg("--spec")
            .arg(&spec)
            .arg("--out")
            .arg(&again),
    );
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&again).unwrap());
}

#[test]
fn analyze_rejects_a_bad_spec_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.json");
    for (text, needle) in [
        (r#"{"haloes": {"linkin_length": 0.2}}"#, "linkin_length"),
        (
            r#"{"stopping": [{"rule": "turnaround", "fraction": -1}]}"#,
            "stopping[0].fraction",
        ),
        (r#"{"snapshots": {"ic": "z99"}}"#, "z99"),
        // Absurd physics, once run to a document of nulls.
        (
            r#"{"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7, "h": 1.7e16}}"#,
            "cosmology.h: 17000000000000000 is not in [0.1, 2]",
        ),
        (
            r#"{"cosmology": {"omega_m": 0.3, "omega_lambda": -1e16, "h": 0.7}}"#,
            "cosmology.omega_lambda",
        ),
        (
            r#"{"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "sigma8": 5e-324}}}"#,
            "correlations.spectrum.sigma8",
        ),
        (
            r#"{"correlations": {"spectrum": {"transfer": "ebw", "gamma": 0.21, "n": 4.1, "sigma8": 0.5}}}"#,
            "correlations.spectrum.n",
        ),
        (r#"{"haloes": {"softening": 1e3}}"#, "haloes.softening"),
        // A cosmology the (Einstein–de Sitter) headers contradict.
        (
            r#"{"cosmology": {"omega_m": 0.3, "omega_lambda": 0.7, "h": 0.7}}"#,
            "but snapshot \"z50\"'s header says Omega0 = 1, OmegaLambda = 0, HubbleParam = 0.5",
        ),
    ] {
        std::fs::write(&spec, text).unwrap();
        let out = ttt()
            .arg("analyze")
            .args(fixture_snapshots())
            .arg("--spec")
            .arg(&spec)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{text}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn demo_runs_the_whole_analysis_and_prints_both_tables() {
    let dir = tempfile::tempdir().unwrap();
    let printed = run_ok(ttt().arg("demo").arg("--dir").arg(dir.path()));
    for needle in [
        "Table 1: spin amplitude ratios",
        "Table 2: angles between spins",
        "TTT/NB       tophat                      50",
        "Stopping fractions",
        "Spin–spin correlations, Fig. 11",
        "Spin–spin correlations, Fig. 12",
        "Direct a = 2 − 6⟨L̂ᵀT̂²L̂⟩",
    ] {
        assert!(printed.contains(needle), "{needle}: {printed}");
    }
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("result.json")).unwrap())
            .unwrap();
    assert!(doc["haloes"].as_array().unwrap().len() > 50);
    assert_eq!(doc["snapshots"].as_array().unwrap().len(), 6);
    // §§7–8: the main selection and the two Fig. 12 ones, four variants and both spectra
    // each; the analytic one is the manifest's.
    let c = &doc["correlations"];
    assert_eq!(c["spectrum"]["analytic_source"], "metadata");
    assert_eq!(c["spectrum"]["analytic"]["gamma"], 0.21);
    let sets = c["sets"].as_array().unwrap();
    assert_eq!(sets.len(), 3);
    for set in sets {
        let variants: Vec<&str> = set["variants"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v["name"].as_str().unwrap())
            .collect();
        assert_eq!(
            variants,
            ["true_ic", "true_select", "ttt_lagrangian", "ttt_select"]
        );
        let sources: Vec<&str> = set["models"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["source"].as_str().unwrap())
            .collect();
        assert_eq!(sources, ["analytic", "measured"]);
    }
    assert_eq!(sets[1]["selection"], "z1.2");
    assert!(sets[2]["haloes"].as_u64() > sets[1]["haloes"].as_u64());
}

#[test]
fn bench_pipeline_times_a_whole_job_on_a_synth_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("u");
    synth_small(&dir, &[]);
    let spec = tmp.path().join("spec.json");
    std::fs::write(&spec, r#"{"haloes": {"min_particles": 10}}"#).unwrap();
    let out = run_ok(
        ttt()
            .args(["bench", "pipeline"])
            .arg(&dir)
            .arg("--spec")
            .arg(&spec),
    );
    let v: Value = serde_json::from_str(&out).unwrap();
    // The same job as `ttt analyze` on the manifest's files, labelled by redshift.
    let mut analyze = ttt();
    analyze.arg("analyze").arg("--spec").arg(&spec);
    for (i, z) in ["50", "3", "1.2", "0.6", "0.2", "0"].iter().enumerate() {
        analyze.arg("--snapshot").arg(format!(
            "z{z}={}",
            dir.join(format!("snapshot_00{i}")).display()
        ));
    }
    let doc: Value = serde_json::from_str(&run_ok(&mut analyze)).unwrap();
    assert_eq!(v["haloes"], doc["haloes"].as_array().unwrap().len(), "{v}");
    assert!(v["haloes"].as_u64().unwrap() > 0, "{v}");
    assert_eq!(v["snapshots"], 6);
    assert_eq!(v["particles_per_snapshot"], 4096);
    for stage in ["fof", "unbind", "proto_haloes", "tophat"] {
        assert!(
            v["stage_seconds"][stage].as_f64().unwrap() >= 0.0,
            "{stage}: {v}"
        );
    }
    assert!(v["total_seconds"].as_f64().unwrap() >= v["analysis_seconds"].as_f64().unwrap());
    assert!(v["peak_rss_bytes"].as_u64().unwrap() > 1 << 20, "{v}");

    // A manifest may only name files beside it.
    let manifest = dir.join("manifest.json");
    let text = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(
        &manifest,
        text.replace("\"snapshot_000\"", "\"../snapshot_000\""),
    )
    .unwrap();
    let out = ttt()
        .args(["bench", "pipeline"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not a plain file name"), "{err}");
    // The halo finder's benchmark still takes a snapshot.
    let out = run_ok(
        ttt()
            .arg("bench")
            .arg(dir.join("snapshot_005"))
            .args(["--repeat", "1"]),
    );
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["n_particles"], 4096, "{v}");
}
