//! The per-halo stage: for a contiguous range of the selected haloes, the proto-halo and its
//! Lagrangian tensors, the true spin at every snapshot, the shear tensor and TTT spin of every
//! method, the third-order term, δ0, λ1 and the stopping times. Each halo is independent of
//! the others (the smoothing plan is fixed for all haloes by [`super::prepare`]), so ranges
//! can run apart and [`super::combine`] takes their records concatenated.

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cosmology::Cosmology;
use crate::progress::Progress;
use crate::snapshot::ids::IdIndex;
use crate::torque::protohalo::{ProtoHalo, centred, phase_space_offsets, true_spin};
use crate::torque::tensors::{Mat3, spin_second_order, spin_third_order};
use crate::torque::tophat::{SmoothedDerivatives, Window, symmetric_eigenvalues};

use super::by_method::ByMethod;
use super::error::{AnalysisError, input_error};
use super::inputs::LabelledSnapshot;
use super::lagrangian::LagrangianPositions;
use super::prepare::{Collapse, Prepared};
use super::shear::{self, IcParticles, SelfGravity};
use super::spec::{ShearMethod, StoppingRule};

/// Everything the later stages need of one halo. Vectors indexed by snapshot follow the order
/// of the snapshots given to [`super::run`] (zero at snapshots the halo was not measured at).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PerHaloRecord {
    /// Position of the halo in the selection's catalogue.
    pub index: usize,
    /// Number of member particles.
    pub n_particles: usize,
    /// Bound mass, M☉/h.
    pub mass: f64,
    /// Top-hat radius R with (4π/3) ρ̄ R³ = mass, comoving Mpc/h.
    pub tophat_radius: f64,
    /// Lagrangian centre of mass q̄ (wrapped into the box), Mpc/h.
    pub q_bar: [f64; 3],
    /// Centre of mass per snapshot, Mpc/h.
    pub x: Vec<[f64; 3]>,
    /// True spin per snapshot, M☉/h · Mpc/h · km/s.
    pub l_true: Vec<[f64; 3]>,
    /// Second-order TTT spin at the IC time, by method (absent where there is no prediction).
    pub l_model: ByMethod<[f64; 3]>,
    /// The deformation (shear) tensor each method used, for the spin–shear alignment.
    pub shear: ByMethod<Mat3>,
    /// The third-order top-hat term alone, at the IC time.
    pub l_third: Option<[f64; 3]>,
    /// Smoothed linear overdensity, extrapolated to a = 1.
    pub delta0: Option<f64>,
    /// Largest eigenvalue of the smoothed −∂S/∂q, extrapolated to a = 1.
    pub lambda1: Option<f64>,
    /// Turn-around time over t0.
    pub t_ta: Option<f64>,
    /// First-axis collapse time over t0.
    pub t_1d: Option<f64>,
}

impl PerHaloRecord {
    /// The halo's t_x of a stopping rule, over t0; `None` if it never collapses.
    pub(super) fn stopping_time(&self, rule: StoppingRule) -> Option<f64> {
        match rule {
            StoppingRule::Turnaround => self.t_ta,
            StoppingRule::FirstAxis => self.t_1d,
            StoppingRule::Fixed => Some(1.0),
        }
    }
}

/// The records of the haloes `range` of the prepared run, in order.
///
/// # Errors
/// A range beyond the catalogue, or cancellation.
pub fn per_halo(
    prepared: &Prepared,
    range: Range<usize>,
    progress: &dyn Progress,
) -> Result<Vec<PerHaloRecord>, AnalysisError> {
    let n = prepared.n_haloes();
    if range.start > range.end || range.end > n {
        return Err(input_error(format!(
            "haloes {range:?} are not a range of the {n} haloes"
        )));
    }
    let stage = prepared.halo_stage();
    let members: Vec<&[u64]> = prepared.catalogue.haloes[range.clone()]
        .iter()
        .map(|h| &h.members[..])
        .collect();
    let protos = stage.protos(&members, &prepared.timeline, "proto_haloes", progress)?;
    let radii = &prepared.radii[range.clone()];
    let points = |radii: &[f64]| -> Vec<([f64; 3], f64)> {
        protos
            .iter()
            .zip(radii)
            .map(|(p, &r)| (p.proto.q_bar, r))
            .collect()
    };
    let smoothed: Option<Vec<SmoothedDerivatives>> = match (&prepared.ic_field, prepared.smoothing)
    {
        (Some(f), Some(plan)) => Some(f.smoothed_planned(
            &points(radii),
            Window::TopHat,
            plan,
            prepared.third_order_smoothing,
            progress,
        )?),
        _ => None,
    };
    let collapse: Vec<Option<Mat3>> = match (&prepared.ic_field, &prepared.collapse) {
        (Some(_), Collapse::Shear) => smoothed
            .as_ref()
            .map(|v| v.iter().map(|s| Some(s.gradient)).collect())
            .unwrap_or_else(|| vec![None; protos.len()]),
        (
            Some(f),
            Collapse::Window {
                window,
                plan,
                radii,
            },
        ) => f
            .smoothed_planned(
                &points(&radii[range.clone()]),
                *window,
                *plan,
                false,
                progress,
            )?
            .iter()
            .map(|s| Some(s.gradient))
            .collect(),
        _ => vec![None; protos.len()],
    };
    Ok(stage.records(protos, range.start, radii, smoothed.as_deref(), &collapse))
}

/// What the per-halo computations share, for the main selection and for the further ones of
/// the correlations.
#[derive(Clone, Copy)]
pub(super) struct HaloStage<'a> {
    pub(super) snaps: &'a [LabelledSnapshot],
    pub(super) indices: &'a [std::sync::Arc<IdIndex>],
    pub(super) lag: &'a LagrangianPositions<'a>,
    pub(super) ic: usize,
    pub(super) box_size: f64,
    pub(super) cosmo: &'a Cosmology,
    pub(super) gravity: SelfGravity,
    /// The methods to run, and whether to add the third-order top-hat term.
    pub(super) methods: &'a [ShearMethod],
    pub(super) third_order: bool,
}

/// A halo before the field: its proto-halo, true spins and fitted tensors.
pub(super) struct Proto {
    pub(super) proto: ProtoHalo,
    pub(super) mass: f64,
    x: Vec<[f64; 3]>,
    l_true: Vec<[f64; 3]>,
    fitted: ByMethod<Mat3>,
}

impl HaloStage<'_> {
    /// One [`Proto`] per halo (given by its member IDs), with centres and true spins at the
    /// snapshots `at_snaps` (which must include the IC one), in parallel.
    pub(super) fn protos(
        &self,
        haloes: &[&[u64]],
        at_snaps: &[usize],
        stage: &str,
        progress: &dyn Progress,
    ) -> Result<Vec<Proto>, AnalysisError> {
        progress.report(stage, 0.0);
        let done = AtomicUsize::new(0);
        let n = haloes.len();
        haloes
            .par_iter()
            .map(|members| {
                progress.check()?;
                let record = self.proto(members, at_snaps)?;
                let k = done.fetch_add(1, Ordering::Relaxed) + 1;
                if k.is_multiple_of(64) || k == n {
                    progress.report(stage, k as f64 / n as f64);
                }
                Ok(record)
            })
            .collect()
    }

    fn proto(&self, members: &[u64], at_snaps: &[usize]) -> Result<Proto, AnalysisError> {
        let (snaps, box_size) = (self.snaps, self.box_size);
        let ic = &snaps[self.ic].snapshot;
        let index_at = |s: usize| self.indices[s].indices_of(members, &snaps[s].label);
        let ic_idx = index_at(self.ic)?;
        let mass: Vec<f64> = ic_idx.iter().map(|&i| ic.particle_mass(i)).collect();
        let q = self.lag.positions_of(members);
        let proto = ProtoHalo::new(&q, &mass, box_size);
        let mut x = vec![[0.0; 3]; snaps.len()];
        let mut l_true = vec![[0.0; 3]; snaps.len()];
        for &s in at_snaps {
            let snap = &snaps[s].snapshot;
            let other;
            let idx: &[usize] = if s == self.ic {
                &ic_idx
            } else {
                other = index_at(s)?;
                &other
            };
            let pos: Vec<[f64; 3]> = idx.iter().map(|&i| snap.pos[i]).collect();
            let vel: Vec<[f64; 3]> = idx.iter().map(|&i| snap.vel[i]).collect();
            let (mean, _) = centred(&pos, &mass, box_size);
            x[s] = mean.map(|c| crate::periodic::wrap(c, box_size));
            l_true[s] = true_spin(&pos, &vel, &mass, snap.scale_factor, box_size);
        }
        let mut fitted = ByMethod::default();
        if self.methods.iter().any(|&m| shear::fits_the_particles(m)) {
            let pos: Vec<[f64; 3]> = ic_idx.iter().map(|&i| ic.pos[i]).collect();
            let vel: Vec<[f64; 3]> = ic_idx.iter().map(|&i| ic.vel[i]).collect();
            let (x_rel, v_rel) = phase_space_offsets(&pos, &vel, &mass, box_size);
            let particles = IcParticles {
                x_rel: &x_rel,
                v_rel: &v_rel,
                q_rel: &proto.q_rel,
                mass: &mass,
            };
            for &method in self.methods {
                fitted.set(
                    method,
                    shear::from_particles(method, &particles, &self.gravity),
                );
            }
        }
        Ok(Proto {
            proto,
            mass: mass.iter().sum(),
            x,
            l_true,
            fitted,
        })
    }

    /// The records of `protos` (the first at catalogue position `first`), from the top-hat
    /// `smoothed` derivatives at their `radii` and the displacement gradients `collapse` of
    /// the spec's [`super::spec::CollapseSpec`] for δ0, λ1 and the stopping times.
    pub(super) fn records(
        &self,
        protos: Vec<Proto>,
        first: usize,
        radii: &[f64],
        smoothed: Option<&[SmoothedDerivatives]>,
        collapse: &[Option<Mat3>],
    ) -> Vec<PerHaloRecord> {
        protos
            .into_iter()
            .enumerate()
            .map(|(i, p)| {
                self.record(
                    p,
                    first + i,
                    radii[i],
                    smoothed.map(|v| &v[i]),
                    collapse[i].as_ref(),
                )
            })
            .collect()
    }

    fn record(
        &self,
        p: Proto,
        index: usize,
        tophat_radius: f64,
        smoothed: Option<&SmoothedDerivatives>,
        collapse: Option<&Mat3>,
    ) -> PerHaloRecord {
        let (cosmo, a_ic) = (self.cosmo, self.gravity.a_ic);
        let vel_per_disp = a_ic * cosmo.hubble(a_ic) * cosmo.growth_rate(a_ic);
        let d_ic = cosmo.growth(a_ic);
        let mut r = PerHaloRecord {
            index,
            n_particles: p.proto.q_rel.len(),
            mass: p.mass,
            tophat_radius,
            q_bar: p.proto.q_bar,
            x: p.x,
            l_true: p.l_true,
            l_model: ByMethod::default(),
            shear: ByMethod::default(),
            l_third: None,
            delta0: None,
            lambda1: None,
            t_ta: None,
            t_1d: None,
        };
        if let Some(grad) = collapse {
            let trace = grad[0][0] + grad[1][1] + grad[2][2];
            let minus = grad.map(|row| row.map(|v| -v));
            let delta0 = -trace / d_ic;
            let lambda1 = symmetric_eigenvalues(&minus)[0] / d_ic;
            r.delta0 = Some(delta0);
            r.lambda1 = Some(lambda1);
            r.t_ta = cosmo
                .turnaround_scale_factor(delta0)
                .map(|a| cosmo.time_over_t0(a))
                .filter(|t| t.is_finite());
            r.t_1d = (lambda1 > 0.0)
                .then(|| cosmo.scale_factor_at_growth(1.0 / lambda1))
                .filter(|a| a.is_finite() && *a > 0.0)
                .map(|a| cosmo.time_over_t0(a))
                .filter(|t| t.is_finite());
        }
        if let Some(sm) = smoothed
            && self.third_order
            && self.methods.contains(&ShearMethod::Tophat)
        {
            let d3 = sm
                .hessian
                .map(|t| t.map(|row| row.map(|v| vel_per_disp * v)));
            r.l_third = Some(spin_third_order(a_ic, &d3, &p.proto.third_moment));
        }
        for &method in self.methods {
            let d = if shear::smooths_the_field(method) {
                smoothed.and_then(|sm| shear::from_field(method, sm, vel_per_disp))
            } else {
                p.fitted.get(method)
            };
            r.shear.set(method, d);
            r.l_model.set(
                method,
                d.map(|d| spin_second_order(a_ic, &d, &p.proto.inertia)),
            );
        }
        r
    }
}
