//! `ttt synth` and `ttt demo`: build the embedded demo universe and write it as Gadget files.

use std::fs;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use ttt_core::cosmology::Cosmology;
use ttt_core::snapshot::gadget::write_file;
use ttt_core::snapshot::{Endian, Format, Layout, SnapshotUnits};
use ttt_core::spectrum::{PowerSpectrum, Transfer};
use ttt_core::synth::{self, LatticeIds, Manifest, ManifestOutput, SynthParams};

/// Parameters of `ttt synth`; every default is the paper's τCDM.
#[derive(Debug, Clone, Args)]
pub struct SynthArgs {
    /// Particles per side (N³ particles).
    #[arg(long, default_value_t = 64)]
    pub grid: usize,
    /// Comoving box side, Mpc/h (21.1375 at N = 64 gives the paper's 1.0e10 M☉/h particles).
    #[arg(long = "box", default_value_t = 21.1375)]
    pub box_mpc_h: f64,
    /// Seed of the initial Gaussian field.
    #[arg(long, default_value_t = 20020325)]
    pub seed: u64,
    /// Redshift of the initial conditions.
    #[arg(long, default_value_t = 50.0)]
    pub z_init: f64,
    /// Output redshifts, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "50,3,1.2,0.6,0.2,0")]
    pub outputs: Vec<f64>,
    /// PM mesh cells per side (default: twice the grid).
    #[arg(long)]
    pub mesh: Option<usize>,
    /// Largest PM step in ln a.
    #[arg(long, default_value_t = 0.03)]
    pub max_dlna: f64,
    /// Ω_m.
    #[arg(long, default_value_t = 1.0)]
    pub omega_m: f64,
    /// Ω_Λ.
    #[arg(long, default_value_t = 0.0)]
    pub omega_lambda: f64,
    /// Dimensionless Hubble parameter.
    #[arg(long, default_value_t = 0.5)]
    pub hubble: f64,
    /// Transfer function: ebw (Efstathiou, Bond & White 1992) or bbks.
    #[arg(long, default_value = "ebw", value_parser = parse_transfer)]
    pub transfer: Transfer,
    /// Shape parameter Γ.
    #[arg(long, default_value_t = 0.21)]
    pub gamma: f64,
    /// Primordial spectral index.
    #[arg(long, default_value_t = 1.0)]
    pub spectral_index: f64,
    /// σ8 at z = 0 (linear).
    #[arg(long, default_value_t = 0.51)]
    pub sigma8: f64,
    /// Gadget file format of the snapshots: 1 or 2.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub format: u8,
    /// Byte order of the snapshots: little or big.
    #[arg(long, default_value = "little", value_parser = parse_endian)]
    pub endian: Endian,
    /// Output directory (created if needed).
    #[arg(long, default_value = "synth-universe")]
    pub dir: PathBuf,
}

fn parse_endian(s: &str) -> Result<Endian, String> {
    match s {
        "little" => Ok(Endian::Little),
        "big" => Ok(Endian::Big),
        other => Err(format!(
            "unknown byte order {other:?} (expected little or big)"
        )),
    }
}

fn parse_transfer(s: &str) -> Result<Transfer, String> {
    match s {
        "ebw" => Ok(Transfer::Ebw),
        "bbks" => Ok(Transfer::Bbks),
        other => Err(format!(
            "unknown transfer function {other:?} (expected ebw or bbks)"
        )),
    }
}

impl SynthArgs {
    /// The defaults, writing into `dir`.
    pub fn defaults_in(dir: PathBuf) -> Self {
        use clap::Parser;
        #[derive(Parser)]
        struct Wrapper {
            #[command(flatten)]
            args: SynthArgs,
        }
        let mut args = Wrapper::parse_from(["synth"]).args;
        args.dir = dir;
        args
    }

    /// The core's parameters.
    ///
    /// # Errors
    /// When the cosmology, the spectrum or a run parameter is impossible.
    pub fn params(&self) -> anyhow::Result<SynthParams> {
        let cosmology = Cosmology::new(self.omega_m, self.omega_lambda, self.hubble)?;
        let spectrum =
            PowerSpectrum::normalized(self.transfer, self.gamma, self.spectral_index, self.sigma8)?;
        let params = SynthParams {
            grid: self.grid,
            box_mpc_h: self.box_mpc_h,
            seed: self.seed,
            z_init: self.z_init,
            outputs_z: self.outputs.clone(),
            mesh: self.mesh.unwrap_or(2 * self.grid),
            max_dlna: self.max_dlna,
            cosmology,
            spectrum,
        };
        params.validate()?;
        Ok(params)
    }
}

/// Runs `ttt synth` and returns the manifest it wrote.
///
/// # Errors
/// Bad parameters or a file that cannot be written (named).
pub fn run_synth(args: &SynthArgs) -> anyhow::Result<Manifest> {
    let params = args.params()?;
    let layout = Layout {
        format: if args.format == 2 {
            Format::Two
        } else {
            Format::One
        },
        endian: args.endian,
        float_bytes: 4,
        id_bytes: if params.grid.pow(3) > u32::MAX as usize {
            8
        } else {
            4
        },
    };
    write_universe(&params, layout, &args.dir)
}

/// Builds the universe of `params` and writes `snapshot_NNN` files (earliest first) and
/// `manifest.json` into `dir`. Each file is written under a temporary name and renamed when
/// complete, so a crash never leaves a truncated snapshot behind under its final name.
///
/// # Errors
/// Bad parameters or a file that cannot be written (named).
pub fn write_universe(
    params: &SynthParams,
    layout: Layout,
    dir: &Path,
) -> anyhow::Result<Manifest> {
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let units = SnapshotUnits::default();
    let show_progress = std::io::stderr().is_terminal();
    let started = Instant::now();
    let mut outputs = Vec::new();
    let summary = synth::run::<anyhow::Error>(
        params,
        |out| {
            let (redshift, scale_factor) = (out.redshift, out.scale_factor);
            let name = format!("snapshot_{:03}", out.index);
            let path = dir.join(&name);
            let file = out.into_snapshot(params).to_gadget(&units);
            write_atomically(&path, |w| Ok(write_file(w, &file, layout)?))?;
            eprintln!(
                "{}wrote {} (z = {}) after {:.1} s",
                if show_progress { "\r" } else { "" },
                path.display(),
                redshift,
                started.elapsed().as_secs_f64()
            );
            outputs.push(ManifestOutput {
                file: name,
                redshift,
                scale_factor,
            });
            Ok(())
        },
        |done, total| {
            if show_progress {
                eprint!("\rPM step {done}/{total}");
            }
        },
    )?;
    let manifest = Manifest {
        params: params.clone(),
        units,
        particle_type: 1,
        particle_mass_msun_h: summary.particle_mass_msun_h,
        softening_mpc_h: summary.softening_mpc_h,
        steps: summary.steps,
        ids: LatticeIds::of(params),
        outputs,
    };
    let json = serde_json::to_string_pretty(&manifest)?;
    write_atomically(&dir.join("manifest.json"), |w| {
        w.write_all(json.as_bytes())?;
        w.write_all(b"\n")?;
        Ok(())
    })?;
    Ok(manifest)
}

fn write_atomically(
    path: &Path,
    body: impl FnOnce(&mut BufWriter<fs::File>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let tmp = path.with_extension("partial");
    let result = (|| -> anyhow::Result<()> {
        let mut w = BufWriter::new(fs::File::create(&tmp)?);
        body(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        fs::rename(&tmp, path)?;
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.with_context(|| format!("cannot write {}", path.display()))
}
