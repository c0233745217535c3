//! §§7–8 for one run: η(r), η₂(r) of every selection in the four variants of Fig. 11, the
//! Catelan–Porciani and Lee–Pen models from the analytic and the measured spectrum with the
//! amplitude a fitted at `fit_radius`, and a estimated directly from the spin–shear alignment.

use crate::alignment::{
    DirectAmplitude, LinearStatistics, MeasuredSpectrum, ModelPoint, direct_amplitude,
    fit_amplitude, model_points,
};
use crate::correlation::{Bins, spin_correlation};
use crate::spectrum::PowerSpectrum;
use crate::torque::tensors::Mat3;

use super::document::{
    AlignmentModel, AmplitudeFit, CorrelationSet, CorrelationVariant, DirectEstimate, SpectrumBin,
    SpectrumReport,
};
use super::haloes::lagrangian_radius;
use super::per_halo::PerHaloRecord;
use super::spec::{CorrelationSpec, ShearMethod};

/// A halo's position and spin.
type Placed = ([f64; 3], [f64; 3]);

/// Separations of each model's plotting curve.
const CURVE_POINTS: usize = 48;

/// The spectra the models are computed from, both linear at z = 0.
pub(super) struct Spectra {
    pub(super) analytic: Option<(PowerSpectrum, &'static str)>,
    pub(super) measured: MeasuredSpectrum,
}

impl Spectra {
    fn sources(&self) -> Vec<(&'static str, &dyn LinearStatistics)> {
        let mut out: Vec<(&'static str, &dyn LinearStatistics)> = Vec::new();
        if let Some((p, _)) = &self.analytic {
            out.push(("analytic", p));
        }
        out.push(("measured", &self.measured));
        out
    }

    /// The measured spectrum in bins of 0.1 dex, beside the analytic one.
    pub(super) fn report(&self, measured_from: &str, grid: usize) -> SpectrumReport {
        let mut bins: Vec<(i64, f64, usize, f64)> = Vec::new();
        for shell in self.measured.shells() {
            if shell.modes == 0 || shell.k <= 0.0 {
                continue;
            }
            let b = (shell.k.log10() * 10.0).floor() as i64;
            let m = shell.modes as f64;
            match bins.last_mut() {
                Some(last) if last.0 == b => {
                    last.1 += m * shell.k;
                    last.2 += shell.modes;
                    last.3 += m * shell.power;
                }
                _ => bins.push((b, m * shell.k, shell.modes, m * shell.power)),
            }
        }
        SpectrumReport {
            analytic: self.analytic.map(|(p, _)| p),
            analytic_source: self.analytic.map(|(_, s)| s.to_string()),
            measured_from: measured_from.to_string(),
            grid,
            bins: bins
                .into_iter()
                .map(|(_, ksum, modes, psum)| {
                    let k = ksum / modes as f64;
                    SpectrumBin {
                        k,
                        modes,
                        measured: psum / modes as f64,
                        analytic: self.analytic.map(|(p, _)| p.power(k)),
                    }
                })
                .collect(),
        }
    }
}

/// One halo selection, with its records.
pub(super) struct Selection<'a> {
    pub(super) label: &'a str,
    pub(super) figure: &'static str,
    pub(super) min_particles: usize,
    pub(super) max_particles: Option<usize>,
    /// Snapshot index of the selection epoch.
    pub(super) at: usize,
    pub(super) records: &'a [PerHaloRecord],
    /// Every method the records hold.
    pub(super) methods: &'a [ShearMethod],
}

/// What is the same for every selection.
pub(super) struct Common<'a> {
    pub(super) spec: &'a CorrelationSpec,
    pub(super) ttt_method: ShearMethod,
    pub(super) ic: usize,
    pub(super) ic_label: &'a str,
    pub(super) box_size: f64,
    pub(super) rho_mean: f64,
    pub(super) spectra: &'a Spectra,
}

impl Common<'_> {
    /// The correlations and models of one selection.
    pub(super) fn set(&self, sel: &Selection) -> CorrelationSet {
        let spec = self.spec;
        let b = &spec.bins;
        let bins = Bins::log(b.r_min, b.r_max, b.count).expect("validated bins");
        let smoothing_mass = spec.smoothing_mass.unwrap_or_else(|| {
            sel.records
                .iter()
                .map(|p| p.mass)
                .fold(f64::INFINITY, f64::min)
        });
        let smoothing_radius = lagrangian_radius(smoothing_mass, self.rho_mean);
        let ttt = self.ttt_method;
        assert!(sel.methods.contains(&ttt), "the TTT method is run");

        let (ic, at) = (self.ic, sel.at);
        let true_at = |s: usize| -> Vec<Placed> {
            sel.records.iter().map(|p| (p.x[s], p.l_true[s])).collect()
        };
        let ttt_at = |pos: &dyn Fn(&PerHaloRecord) -> [f64; 3]| -> Vec<Placed> {
            sel.records
                .iter()
                .filter_map(|p| Some((pos(p), p.l_model.get(ttt)?)))
                .collect()
        };
        let variants_input: [(&str, String, String, Vec<Placed>); 4] = [
            (
                "true_ic",
                format!("true at {}", self.ic_label),
                self.ic_label.to_string(),
                true_at(ic),
            ),
            (
                "true_select",
                format!("true at {}", sel.label),
                sel.label.to_string(),
                true_at(at),
            ),
            (
                "ttt_lagrangian",
                "ttt".into(),
                "lagrangian".into(),
                ttt_at(&|p| p.q_bar),
            ),
            (
                "ttt_select",
                "ttt".into(),
                sel.label.to_string(),
                ttt_at(&|p| p.x[at]),
            ),
        ];
        let variants: Vec<CorrelationVariant> = variants_input
            .into_iter()
            .map(|(name, spins, positions, haloes)| {
                let (pos, l): (Vec<[f64; 3]>, Vec<[f64; 3]>) = haloes.into_iter().unzip();
                let with_spin = l.iter().filter(|v| v.iter().any(|c| *c != 0.0)).count();
                CorrelationVariant {
                    name: name.into(),
                    spins,
                    positions,
                    haloes: with_spin,
                    bins: spin_correlation(&pos, &l, self.box_size, &bins, &spec.errors),
                }
            })
            .collect();

        let centres: Vec<f64> = variants[0].bins.iter().map(|b| b.r).collect();
        let fit_bin = centres
            .iter()
            .zip(bins.edges().windows(2))
            .position(|(_, e)| e[0] <= spec.fit_radius && spec.fit_radius < e[1])
            .expect("validated fit radius");
        let curve_r: Vec<f64> = (0..CURVE_POINTS)
            .map(|i| {
                let t = i as f64 / (CURVE_POINTS - 1) as f64;
                (b.r_min.ln() + t * (b.r_max / b.r_min).ln()).exp()
            })
            .collect();
        let models = self
            .spectra
            .sources()
            .into_iter()
            .map(|(source, stats)| {
                let at_bins = model_points(stats, &centres, smoothing_radius);
                let point: &ModelPoint = &at_bins[fit_bin];
                let mut fits = Vec::new();
                for v in &variants {
                    let bin = &v.bins[fit_bin];
                    for (model, shape) in [
                        ("catelan_porciani", point.catelan_porciani),
                        ("catelan_porciani_printed", point.catelan_porciani_printed),
                        ("lee_pen", point.lee_pen),
                    ] {
                        let amplitude = fit_amplitude(
                            bin.eta2.unwrap_or(f64::NAN),
                            bin.eta2_error.unwrap_or(f64::NAN),
                            shape,
                        );
                        fits.push(AmplitudeFit {
                            variant: v.name.clone(),
                            model: model.into(),
                            r: bin.r,
                            eta2: bin.eta2,
                            eta2_error: bin.eta2_error,
                            amplitude,
                        });
                    }
                }
                AlignmentModel {
                    source: source.into(),
                    sigma_m: stats.sigma_sq(smoothing_radius).sqrt(),
                    at_bins,
                    curve: model_points(stats, &curve_r, smoothing_radius),
                    fits,
                }
            })
            .collect();

        // The direct estimate: every kind of spin against every method's shear.
        let mut direct = Vec::new();
        for (spins_name, spins_of) in [
            ("true_ic", SpinKind::True(ic)),
            ("true_select", SpinKind::True(at)),
            ("ttt", SpinKind::Ttt(ttt)),
        ] {
            for &method in sel.methods {
                let pairs: Vec<([f64; 3], Mat3)> = sel
                    .records
                    .iter()
                    .filter_map(|p| {
                        let l = match spins_of {
                            SpinKind::True(s) => p.l_true[s],
                            SpinKind::Ttt(m) => p.l_model.get(m)?,
                        };
                        Some((l, p.shear.get(method)?))
                    })
                    .collect();
                let (l, t): (Vec<[f64; 3]>, Vec<Mat3>) = pairs.into_iter().unzip();
                let amplitude: Option<DirectAmplitude> = direct_amplitude(&l, &t);
                direct.push(DirectEstimate {
                    spins: spins_name.into(),
                    shear: method.name().into(),
                    amplitude,
                });
            }
        }

        CorrelationSet {
            selection: sel.label.to_string(),
            figure: sel.figure.into(),
            min_particles: sel.min_particles,
            max_particles: sel.max_particles,
            haloes: sel.records.len(),
            smoothing_mass,
            smoothing_radius,
            variants,
            models,
            direct,
        }
    }
}

#[derive(Clone, Copy)]
enum SpinKind {
    True(usize),
    Ttt(ShearMethod),
}
