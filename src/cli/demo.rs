//! `ttt demo`: the embedded default universe, then the whole analysis on it.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

use ttt_core::analysis::spec::{JobSpec, SelectionSpec};

use super::UnitArgs;
use super::analyze::{AnalyzeArgs, analyze, format_tables};
use super::synth::{SynthArgs, run_synth};

/// The paper's spec, plus the Fig. 12 selections: haloes at z = 1.2 (the demo's output
/// nearest the paper's z = 1) with more than 99 and more than 9 particles.
fn demo_spec() -> JobSpec {
    let mut spec = JobSpec::default();
    if let Some(c) = spec.correlations.as_mut() {
        c.selections = [99, 9]
            .map(|min_particles| SelectionSpec {
                snapshot: "z1.2".into(),
                min_particles,
                max_particles: None,
            })
            .into();
    }
    spec
}

/// Builds the default demo universe in `dir`, runs the paper's whole analysis on its six
/// snapshots (`result.json`), and prints Tables 1 and 2.
///
/// # Errors
/// As `ttt synth` and `ttt haloes`.
pub fn run_demo(dir: PathBuf) -> anyhow::Result<()> {
    let args = SynthArgs::defaults_in(dir.clone());
    let started = Instant::now();
    let manifest = run_synth(&args)?;
    let p = &manifest.params;
    println!(
        "Demo universe in {}: {}³ particles of {:.4e} M☉/h in a {} Mpc/h box, τCDM (Ω_m = {}, \
         h = {}, Γ = {}, σ8 = {}), {} PM steps on a {}³ mesh, {:.1} s.",
        dir.display(),
        p.grid,
        manifest.particle_mass_msun_h,
        p.box_mpc_h,
        p.cosmology.omega_m,
        p.cosmology.h,
        p.spectrum.gamma,
        p.spectrum.sigma8,
        manifest.steps,
        p.mesh,
        started.elapsed().as_secs_f64()
    );
    println!("{:<14} {:>8} {:>10}", "file", "z", "a");
    for o in &manifest.outputs {
        println!("{:<14} {:>8} {:>10.6}", o.file, o.redshift, o.scale_factor);
    }

    // Every output, labelled by its nominal redshift, through the whole analysis.
    let snapshots: Vec<(String, PathBuf)> = manifest
        .outputs
        .iter()
        .map(|o| (format!("z{}", o.redshift), dir.join(&o.file)))
        .collect();
    let out = dir.join("result.json");
    let args = AnalyzeArgs {
        snapshots,
        catalogues: Vec::new(),
        spec: None,
        softening: None,
        particle_type: 1,
        units: UnitArgs::default(),
        out: Some(out.clone()),
        haloes_csv: None,
        haloes_hdf5: None,
        tables: true,
        timings: false,
    };
    let started = Instant::now();
    let result = analyze(demo_spec(), &args)?;
    let text = serde_json::to_string_pretty(&result)? + "\n";
    std::fs::write(&out, text).with_context(|| format!("cannot write {}", out.display()))?;
    let s = &result.unbinding;
    println!(
        "\nAnalysis ({:.1} s): {} FoF groups of ≥ 20 (b = 0.2) at z = 0, {} haloes with \
         100 < N_bound ≤ 3000 after unbinding; {} groups above 100 end with ≤ 10 bound particles.",
        started.elapsed().as_secs_f64(),
        s.n_fof_groups,
        s.n_selected,
        s.fof_over_100_bound_at_most_10
    );
    for b in &s.removed_fraction_by_size {
        match b.mean_removed_fraction {
            Some(f) => println!(
                "  {:>4} < N_bound ≤ {:<4}: {:>4} haloes, mean unbound mass fraction {:.1} %",
                b.n_min,
                b.n_max,
                b.n_haloes,
                100.0 * f
            ),
            None => println!("  {:>4} < N_bound ≤ {:<4}: no haloes", b.n_min, b.n_max),
        }
    }
    print!("{}", format_tables(&result));
    println!("\nresult document: {}", out.display());
    println!("manifest: {}", dir.join("manifest.json").display());
    Ok(())
}
