//! `ttt demo`: the embedded default universe, then the analysis on it.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

use super::haloes::{HaloArgs, haloes_of, to_json};
use super::synth::{SynthArgs, run_synth};

/// Builds the default demo universe in `dir`, finds the haloes of its z = 0 snapshot as the
/// paper does (`haloes_z0.json`), and prints what was made.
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

    let last = manifest
        .outputs
        .last()
        .context("the demo universe has no outputs")?;
    let z0 = dir.join(&last.file);
    let halo_args = HaloArgs::defaults_for(&z0)?;
    let started = Instant::now();
    let result = haloes_of(&z0, &halo_args)?;
    let out = dir.join("haloes_z0.json");
    let text = serde_json::to_string_pretty(&to_json(&result, true))? + "\n";
    std::fs::write(&out, text).with_context(|| format!("cannot write {}", out.display()))?;
    let s = &result.catalogue.summary;
    println!(
        "\nHaloes at z = {} ({:.1} s): {} FoF groups of ≥ 20 (b = 0.2), {} with 100 < N_bound ≤ 3000 \
         after unbinding; {} groups above 100 end with ≤ 10 bound particles.",
        result.redshift,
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
    println!("catalogue: {}", out.display());
    println!("manifest: {}", dir.join("manifest.json").display());
    Ok(())
}
