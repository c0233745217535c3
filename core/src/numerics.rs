//! Small numerical building blocks: adaptive quadrature, root bracketing and ODE steps.
//!
//! - [`integrate`] / [`integrate_with`]: globally adaptive Gauss–Kronrod (7–15 point) quadrature,
//!   the QAG scheme of QUADPACK (Piessens et al. 1983).
//! - [`gauss_legendre`]: Gauss–Legendre nodes and weights for fixed composite rules.
//! - [`brent`]: Brent's (1973) bracketing root finder.
//! - [`rk4_step`] and [`integrate_ode`]: classical Runge–Kutta and adaptive Dormand–Prince
//!   5(4) (Dormand & Prince 1980) integration of small ODE systems.
//!
//! None of these panic on bad input: failures are reported in the returned value.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use thiserror::Error;

// ---------------------------------------------------------------------------------------------
// Quadrature
// ---------------------------------------------------------------------------------------------

/// Kronrod 15-point abscissae on [−1, 1] (non-negative half, descending); the odd-indexed ones
/// are the 7-point Gauss nodes.
#[allow(clippy::excessive_precision)] // QUADPACK's published digits
const XGK: [f64; 8] = [
    0.991_455_371_120_812_639_206_854_697_526_329,
    0.949_107_912_342_758_524_526_189_684_047_851,
    0.864_864_423_359_769_072_789_712_788_640_926,
    0.741_531_185_599_394_439_863_864_773_280_788,
    0.586_087_235_467_691_130_294_144_845_693_013,
    0.405_845_151_377_397_166_906_606_412_076_961,
    0.207_784_955_007_898_467_600_689_403_773_245,
    0.0,
];

/// Kronrod 15-point weights matching [`XGK`].
#[allow(clippy::excessive_precision)] // QUADPACK's published digits
const WGK: [f64; 8] = [
    0.022_935_322_010_529_224_963_732_008_058_970,
    0.063_092_092_629_978_553_290_700_663_189_204,
    0.104_790_010_322_250_183_839_876_322_541_518,
    0.140_653_259_715_525_918_745_189_590_510_238,
    0.169_004_726_639_267_902_826_583_426_598_550,
    0.190_350_578_064_785_409_913_256_402_421_014,
    0.204_432_940_075_298_892_414_161_999_234_649,
    0.209_482_141_084_727_828_012_999_174_891_714,
];

/// Gauss 7-point weights for the nodes XGK[1], XGK[3], XGK[5], XGK[7].
#[allow(clippy::excessive_precision)] // QUADPACK's published digits
const WG: [f64; 4] = [
    0.129_484_966_168_869_693_270_611_432_679_082,
    0.279_705_391_489_276_667_901_467_771_423_780,
    0.381_830_050_505_118_944_950_369_775_488_975,
    0.417_959_183_673_469_387_755_102_040_816_327,
];

/// Options for [`integrate_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadOptions {
    /// Absolute error target (≥ 0).
    pub abs_tol: f64,
    /// Relative error target (≥ 0), relative to |∫f|.
    pub rel_tol: f64,
    /// Maximum number of subintervals before giving up (reported as `converged = false`).
    pub max_intervals: usize,
}

impl Default for QuadOptions {
    /// Relative accuracy 1e-12, no absolute floor, at most 2000 subintervals.
    fn default() -> Self {
        Self {
            abs_tol: 0.0,
            rel_tol: 1e-12,
            max_intervals: 2000,
        }
    }
}

/// The outcome of an adaptive quadrature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integral {
    /// The estimate of ∫ f.
    pub value: f64,
    /// Estimated absolute error (QUADPACK's heuristic, usually pessimistic).
    pub error: f64,
    /// Number of integrand evaluations.
    pub evaluations: usize,
    /// Whether the requested tolerance was met (false also when the integrand was not finite).
    pub converged: bool,
}

/// One Gauss–Kronrod 15-point panel on [a, b]: (Kronrod value, error estimate, whether the
/// estimate is at the rounding floor, so that bisecting cannot improve it).
fn gk15<F: FnMut(f64) -> f64>(f: &mut F, a: f64, b: f64) -> (f64, f64, bool) {
    let centre = 0.5 * (a + b);
    let half = 0.5 * (b - a);
    let fc = f(centre);
    let mut resk = fc * WGK[7];
    let mut resg = fc * WG[3];
    let mut resabs = resk.abs();
    let mut fv1 = [0.0; 7];
    let mut fv2 = [0.0; 7];
    for j in 0..7 {
        let dx = half * XGK[j];
        let f1 = f(centre - dx);
        let f2 = f(centre + dx);
        fv1[j] = f1;
        fv2[j] = f2;
        resk += WGK[j] * (f1 + f2);
        resabs += WGK[j] * (f1.abs() + f2.abs());
        if j % 2 == 1 {
            resg += WG[j / 2] * (f1 + f2);
        }
    }
    let mean = 0.5 * resk;
    let mut resasc = WGK[7] * (fc - mean).abs();
    for j in 0..7 {
        resasc += WGK[j] * ((fv1[j] - mean).abs() + (fv2[j] - mean).abs());
    }
    let h = half.abs();
    let result = resk * half;
    resabs *= h;
    resasc *= h;
    let mut err = ((resk - resg) * half).abs();
    if resasc != 0.0 && err != 0.0 {
        err = resasc * (200.0 * err / resasc).powf(1.5).min(1.0);
    }
    // The error cannot be smaller than rounding in the sum itself.
    let floor = 50.0 * f64::EPSILON * resabs;
    let at_floor = err <= floor;
    if resabs > f64::MIN_POSITIVE / (50.0 * f64::EPSILON) {
        err = err.max(floor);
    }
    (result, err, at_floor)
}

struct Panel {
    a: f64,
    b: f64,
    value: f64,
    error: f64,
    at_floor: bool,
}

impl PartialEq for Panel {
    fn eq(&self, other: &Self) -> bool {
        self.error.total_cmp(&other.error) == Ordering::Equal
    }
}
impl Eq for Panel {}
impl PartialOrd for Panel {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Panel {
    fn cmp(&self, other: &Self) -> Ordering {
        self.error.total_cmp(&other.error)
    }
}

/// The first `(name, value, range)` whose value lies outside its closed range (NaN and
/// infinities do), as its name and what is wrong: the check of stated physical parameters.
pub fn first_out_of_range<const N: usize>(
    params: [(&'static str, f64, std::ops::RangeInclusive<f64>); N],
) -> Option<(&'static str, String)> {
    params
        .into_iter()
        .find(|(_, v, range)| !range.contains(v))
        .map(|(name, v, range)| {
            (
                name,
                format!("{v} is not in [{}, {}]", range.start(), range.end()),
            )
        })
}

/// ∫ₐᵇ f(x) dx to relative accuracy `rel_tol`, by [`integrate_with`] with default options
/// otherwise. The bounds may be in either order; a = b gives 0.
pub fn integrate<F: FnMut(f64) -> f64>(f: F, a: f64, b: f64, rel_tol: f64) -> Integral {
    integrate_with(
        f,
        a,
        b,
        &QuadOptions {
            rel_tol,
            ..QuadOptions::default()
        },
    )
}

/// ∫ₐᵇ f(x) dx by globally adaptive Gauss–Kronrod 7–15 quadrature (QUADPACK's QAG): the panel
/// with the largest error estimate is bisected until the total error is below
/// max(`abs_tol`, `rel_tol`·|∫f|) or `max_intervals` panels exist.
///
/// Endpoints are never evaluated, so integrable endpoint singularities are handled (slowly).
/// Accuracy is limited to about 50ε·∫|f| by rounding: a tolerance below that stops at the
/// rounding floor and still reports `converged`. Non-finite bounds or integrand values give
/// `value = NaN`, `converged = false`.
pub fn integrate_with<F: FnMut(f64) -> f64>(
    mut f: F,
    a: f64,
    b: f64,
    opts: &QuadOptions,
) -> Integral {
    if !(a.is_finite() && b.is_finite()) {
        return Integral {
            value: f64::NAN,
            error: f64::INFINITY,
            evaluations: 0,
            converged: false,
        };
    }
    if a == b {
        return Integral {
            value: 0.0,
            error: 0.0,
            evaluations: 0,
            converged: true,
        };
    }
    let (value, error, at_floor) = gk15(&mut f, a, b);
    let mut evaluations = 15;
    let mut total = value;
    let mut total_err = error;
    let mut heap = BinaryHeap::new();
    heap.push(Panel {
        a,
        b,
        value,
        error,
        at_floor,
    });
    // Set when the worst panel is limited by rounding: the result is as good as it gets.
    let mut rounding_limited = false;
    let max_intervals = opts.max_intervals.max(1);
    loop {
        if !total.is_finite() || !total_err.is_finite() {
            return Integral {
                value: f64::NAN,
                error: f64::INFINITY,
                evaluations,
                converged: false,
            };
        }
        let target = opts.abs_tol.max(opts.rel_tol * total.abs());
        if total_err <= target {
            return Integral {
                value: total,
                error: total_err,
                evaluations,
                converged: true,
            };
        }
        if heap.len() >= max_intervals {
            break;
        }
        let Some(worst) = heap.pop() else { break };
        let mid = 0.5 * (worst.a + worst.b);
        // Stop when the panel can no longer be split in floating point, or splitting cannot
        // reduce its error.
        if worst.at_floor || mid <= worst.a.min(worst.b) || mid >= worst.a.max(worst.b) {
            rounding_limited = worst.at_floor;
            heap.push(worst);
            break;
        }
        let (v1, e1, f1) = gk15(&mut f, worst.a, mid);
        let (v2, e2, f2) = gk15(&mut f, mid, worst.b);
        evaluations += 30;
        total += v1 + v2 - worst.value;
        total_err += e1 + e2 - worst.error;
        heap.push(Panel {
            a: worst.a,
            b: mid,
            value: v1,
            error: e1,
            at_floor: f1,
        });
        heap.push(Panel {
            a: mid,
            b: worst.b,
            value: v2,
            error: e2,
            at_floor: f2,
        });
    }
    // Re-add from the panels to shed the drift of the running sums.
    let (mut value, mut error) = (0.0, 0.0);
    for p in &heap {
        value += p.value;
        error += p.error;
    }
    let target = opts.abs_tol.max(opts.rel_tol * value.abs());
    let converged = value.is_finite() && (error <= target || rounding_limited);
    Integral {
        value,
        error,
        evaluations,
        converged,
    }
}

/// Nodes and weights of the n-point Gauss–Legendre rule on [−1, 1], nodes ascending, computed
/// by Newton iteration on the Legendre recurrence (accurate to rounding for n up to several
/// hundred). n = 0 gives empty vectors.
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    let nf = n as f64;
    for i in 0..n.div_ceil(2) {
        // Tricomi's initial guess for the i-th largest root.
        let theta = std::f64::consts::PI * (i as f64 + 0.75) / (nf + 0.5);
        let mut z = theta.cos() * (1.0 - (nf - 1.0) / (8.0 * nf * nf * nf));
        let mut dp = 1.0;
        for _ in 0..100 {
            let (p, d) = legendre_and_derivative(n, z);
            dp = d;
            let dz = p / d;
            z -= dz;
            if dz.abs() <= 1e-16 * z.abs().max(1e-300) {
                break;
            }
        }
        let (_, d) = legendre_and_derivative(n, z);
        if d.is_finite() {
            dp = d;
        }
        let wi = 2.0 / ((1.0 - z * z) * dp * dp);
        x[i] = -z;
        x[n - 1 - i] = z;
        w[i] = wi;
        w[n - 1 - i] = wi;
    }
    if n % 2 == 1 {
        x[n / 2] = 0.0;
    }
    (x, w)
}

/// P_n(z) and P_n'(z) by the three-term recurrence.
fn legendre_and_derivative(n: usize, z: f64) -> (f64, f64) {
    let (mut p0, mut p1) = (1.0, z);
    if n == 0 {
        return (1.0, 0.0);
    }
    for k in 2..=n {
        let kf = k as f64;
        let p2 = ((2.0 * kf - 1.0) * z * p1 - (kf - 1.0) * p0) / kf;
        p0 = p1;
        p1 = p2;
    }
    let nf = n as f64;
    (p1, nf * (z * p1 - p0) / (z * z - 1.0))
}

// ---------------------------------------------------------------------------------------------
// Root finding
// ---------------------------------------------------------------------------------------------

/// Why a root search failed.
#[derive(Debug, Error, Clone, Copy, PartialEq)]
pub enum RootError {
    /// f(a) and f(b) have the same sign (or the bracket is degenerate).
    #[error("root not bracketed: f(a) = {fa}, f(b) = {fb}")]
    NotBracketed {
        /// f at the first bound.
        fa: f64,
        /// f at the second bound.
        fb: f64,
    },
    /// The function returned NaN or ±∞, or a bound was not finite.
    #[error("function value or bound not finite")]
    NonFinite,
    /// The iteration limit was reached before the tolerance.
    #[error("no convergence after {0} iterations")]
    MaxIterations(usize),
}

/// A root of f in the bracket [a, b] (f(a)·f(b) ≤ 0) by Brent's (1973) method: inverse
/// quadratic interpolation and secant steps, safeguarded by bisection, so convergence is
/// guaranteed and usually superlinear. Converges when the bracket is narrower than
/// `xtol` + 4ε|x|.
///
/// # Errors
/// [`RootError::NotBracketed`] when f(a) and f(b) have the same sign, [`RootError::NonFinite`]
/// for non-finite bounds or values, [`RootError::MaxIterations`] after `max_iter` steps.
pub fn brent<F: FnMut(f64) -> f64>(
    mut f: F,
    a: f64,
    b: f64,
    xtol: f64,
    max_iter: usize,
) -> Result<f64, RootError> {
    if !(a.is_finite() && b.is_finite()) {
        return Err(RootError::NonFinite);
    }
    let (mut a, mut b) = (a, b);
    let (mut fa, mut fb) = (f(a), f(b));
    if !(fa.is_finite() && fb.is_finite()) {
        return Err(RootError::NonFinite);
    }
    if fa == 0.0 {
        return Ok(a);
    }
    if fb == 0.0 {
        return Ok(b);
    }
    if fa.signum() == fb.signum() {
        return Err(RootError::NotBracketed { fa, fb });
    }
    let xtol = xtol.max(0.0);
    let (mut c, mut fc) = (a, fa);
    let (mut d, mut e) = (b - a, b - a);
    for _ in 0..max_iter {
        if fb.signum() == fc.signum() {
            c = a;
            fc = fa;
            d = b - a;
            e = d;
        }
        if fc.abs() < fb.abs() {
            a = b;
            b = c;
            c = a;
            fa = fb;
            fb = fc;
            fc = fa;
        }
        let tol1 = 2.0 * f64::EPSILON * b.abs() + 0.5 * xtol;
        let xm = 0.5 * (c - b);
        if xm.abs() <= tol1 || fb == 0.0 {
            return Ok(b);
        }
        if e.abs() >= tol1 && fa.abs() > fb.abs() {
            let s = fb / fa;
            let (mut p, mut q);
            if a == c {
                p = 2.0 * xm * s;
                q = 1.0 - s;
            } else {
                let qq = fa / fc;
                let r = fb / fc;
                p = s * (2.0 * xm * qq * (qq - r) - (b - a) * (r - 1.0));
                q = (qq - 1.0) * (r - 1.0) * (s - 1.0);
            }
            if p > 0.0 {
                q = -q;
            }
            p = p.abs();
            let min1 = 3.0 * xm * q - (tol1 * q).abs();
            let min2 = (e * q).abs();
            if 2.0 * p < min1.min(min2) {
                e = d;
                d = p / q;
            } else {
                d = xm;
                e = d;
            }
        } else {
            d = xm;
            e = d;
        }
        a = b;
        fa = fb;
        b += if d.abs() > tol1 { d } else { tol1.copysign(xm) };
        fb = f(b);
        if !fb.is_finite() {
            return Err(RootError::NonFinite);
        }
    }
    Err(RootError::MaxIterations(max_iter))
}

// ---------------------------------------------------------------------------------------------
// ODEs
// ---------------------------------------------------------------------------------------------

/// One classical fourth-order Runge–Kutta step of y' = f(t, y) from (t, y) with step h.
pub fn rk4_step<const N: usize, F: FnMut(f64, &[f64; N]) -> [f64; N]>(
    f: &mut F,
    t: f64,
    y: &[f64; N],
    h: f64,
) -> [f64; N] {
    let k1 = f(t, y);
    let k2 = f(t + 0.5 * h, &axpy(y, 0.5 * h, &k1));
    let k3 = f(t + 0.5 * h, &axpy(y, 0.5 * h, &k2));
    let k4 = f(t + h, &axpy(y, h, &k3));
    let mut out = *y;
    for i in 0..N {
        out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

fn axpy<const N: usize>(y: &[f64; N], h: f64, k: &[f64; N]) -> [f64; N] {
    let mut out = *y;
    for i in 0..N {
        out[i] += h * k[i];
    }
    out
}

/// Options for [`integrate_ode`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdeOptions {
    /// Relative tolerance per step.
    pub rtol: f64,
    /// Absolute tolerance per step.
    pub atol: f64,
    /// Maximum number of accepted plus rejected steps.
    pub max_steps: usize,
}

impl Default for OdeOptions {
    /// rtol = 1e-10, atol = 1e-12, at most 100 000 steps.
    fn default() -> Self {
        Self {
            rtol: 1e-10,
            atol: 1e-12,
            max_steps: 100_000,
        }
    }
}

/// Why an ODE integration failed.
#[derive(Debug, Error, Clone, Copy, PartialEq)]
pub enum OdeError {
    /// The step limit was reached at time `t`.
    #[error("ODE step limit reached at t = {t}")]
    MaxSteps {
        /// Time reached.
        t: f64,
    },
    /// The step size underflowed or the solution became non-finite at time `t`.
    #[error("ODE integration failed (step underflow or non-finite state) at t = {t}")]
    Failed {
        /// Time reached.
        t: f64,
    },
}

/// Integrates y' = f(t, y) from (t0, y0) to t1 (either direction) with the adaptive
/// Dormand–Prince 5(4) method (Dormand & Prince 1980; local extrapolation, standard step-size
/// control on the mixed error norm max |err_i| / (atol + rtol |y_i|)). Returns y(t1).
///
/// # Errors
/// [`OdeError::MaxSteps`] when `max_steps` is exhausted, [`OdeError::Failed`] when the state
/// becomes non-finite or the step size underflows.
pub fn integrate_ode<const N: usize, F: FnMut(f64, &[f64; N]) -> [f64; N]>(
    mut f: F,
    t0: f64,
    y0: [f64; N],
    t1: f64,
    opts: &OdeOptions,
) -> Result<[f64; N], OdeError> {
    const C: [f64; 6] = [0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0];
    const A21: f64 = 0.2;
    const A3: [f64; 2] = [3.0 / 40.0, 9.0 / 40.0];
    const A4: [f64; 3] = [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0];
    const A5: [f64; 4] = [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
    ];
    const A6: [f64; 5] = [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
    ];
    const B: [f64; 6] = [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ];
    // Fifth- minus fourth-order weights.
    const E: [f64; 7] = [
        71.0 / 57600.0,
        0.0,
        -71.0 / 16695.0,
        71.0 / 1920.0,
        -17253.0 / 339200.0,
        22.0 / 525.0,
        -1.0 / 40.0,
    ];
    if !(t0.is_finite() && t1.is_finite()) {
        return Err(OdeError::Failed { t: t0 });
    }
    let span = t1 - t0;
    if span == 0.0 {
        return Ok(y0);
    }
    let dir = span.signum();
    let mut t = t0;
    let mut y = y0;
    let mut h = span.abs() * 1e-3;
    let mut k1 = f(t, &y);
    for _ in 0..opts.max_steps {
        let remaining = (t1 - t) * dir;
        if remaining <= 0.0 {
            return Ok(y);
        }
        let last = h >= remaining;
        let hs = if last { remaining } else { h } * dir;
        let stage = |coef: &[f64], ks: &[&[f64; N]]| {
            let mut out = y;
            for i in 0..N {
                let mut s = 0.0;
                for (c, k) in coef.iter().zip(ks) {
                    s += c * k[i];
                }
                out[i] += hs * s;
            }
            out
        };
        let k2 = f(t + C[0] * hs, &stage(&[A21], &[&k1]));
        let k3 = f(t + C[1] * hs, &stage(&A3, &[&k1, &k2]));
        let k4 = f(t + C[2] * hs, &stage(&A4, &[&k1, &k2, &k3]));
        let k5 = f(t + C[3] * hs, &stage(&A5, &[&k1, &k2, &k3, &k4]));
        let k6 = f(t + C[4] * hs, &stage(&A6, &[&k1, &k2, &k3, &k4, &k5]));
        let y_new = stage(&B, &[&k1, &k2, &k3, &k4, &k5, &k6]);
        let k7 = f(t + C[5] * hs, &y_new);
        let mut err: f64 = 0.0;
        for i in 0..N {
            let e = hs
                * (E[0] * k1[i]
                    + E[2] * k3[i]
                    + E[3] * k4[i]
                    + E[4] * k5[i]
                    + E[5] * k6[i]
                    + E[6] * k7[i]);
            let sc = opts.atol + opts.rtol * y[i].abs().max(y_new[i].abs());
            err = err.max((e / sc).abs());
        }
        if !err.is_finite() || y_new.iter().any(|v| !v.is_finite()) {
            // Retry with a much smaller step before giving up.
            h *= 0.1;
            if h <= f64::EPSILON * t.abs().max(span.abs()) {
                return Err(OdeError::Failed { t });
            }
            continue;
        }
        if err <= 1.0 {
            t = if last { t1 } else { t + hs };
            y = y_new;
            k1 = k7; // first-same-as-last
        }
        let factor = if err == 0.0 {
            5.0
        } else {
            (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
        };
        h = hs.abs() * factor;
        if h <= f64::EPSILON * t.abs().max(span.abs()) {
            return Err(OdeError::Failed { t });
        }
    }
    if (t1 - t) * dir <= 0.0 {
        return Ok(y);
    }
    Err(OdeError::MaxSteps { t })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kronrod_rule_is_exact_to_degree_22_and_gauss_to_13() {
        // ∫_{-1}^{1} x^m dx = 2/(m+1) for even m, 0 for odd m.
        for m in 0..=22 {
            let mut k = WGK[7] * if m == 0 { 1.0 } else { 0.0 };
            let mut g = WG[3] * if m == 0 { 1.0 } else { 0.0 };
            for j in 0..7 {
                let v = XGK[j].powi(m) + (-XGK[j]).powi(m);
                k += WGK[j] * v;
                if j % 2 == 1 {
                    g += WG[j / 2] * v;
                }
            }
            let exact = if m % 2 == 0 {
                2.0 / (m as f64 + 1.0)
            } else {
                0.0
            };
            assert!(
                (k - exact).abs() < 1e-15,
                "Kronrod degree {m}: {k} vs {exact}"
            );
            if m <= 13 {
                assert!(
                    (g - exact).abs() < 1e-15,
                    "Gauss degree {m}: {g} vs {exact}"
                );
            }
        }
    }

    #[test]
    fn adaptive_quadrature_known_integrals() {
        let r = integrate(f64::exp, 0.0, 1.0, 1e-14);
        assert!(r.converged && (r.value - (1f64.exp() - 1.0)).abs() < 1e-14);
        // Reversed bounds change sign.
        let r = integrate(f64::exp, 1.0, 0.0, 1e-14);
        assert!((r.value + (1f64.exp() - 1.0)).abs() < 1e-14);
        // Integrable endpoint singularity.
        let r = integrate(|x: f64| 1.0 / x.sqrt(), 0.0, 1.0, 1e-10);
        assert!(r.converged && (r.value - 2.0).abs() < 1e-9, "{r:?}");
        // Many oscillations.
        let r = integrate(
            |x: f64| x.sin().powi(2),
            0.0,
            100.0 * std::f64::consts::PI,
            1e-12,
        );
        assert!(
            r.converged && (r.value - 50.0 * std::f64::consts::PI).abs() < 1e-9,
            "{r:?}"
        );
        // Sharp peak (Lorentzian).
        let eps = 1e-4;
        let r = integrate(|x: f64| eps / (x * x + eps * eps), -1.0, 1.0, 1e-12);
        let exact = 2.0 * (1.0 / eps).atan();
        assert!(r.converged && (r.value - exact).abs() < 1e-10, "{r:?}");
        // Degenerate and non-finite cases.
        assert_eq!(integrate(f64::exp, 2.0, 2.0, 1e-12).value, 0.0);
        let r = integrate(|x: f64| 1.0 / x, -1.0, 1.0 + 1e-3, 1e-12);
        assert!(!r.converged || r.value.is_finite());
        let r = integrate(|_| f64::NAN, 0.0, 1.0, 1e-12);
        assert!(r.value.is_nan() && !r.converged);
    }

    #[test]
    fn gauss_legendre_rules() {
        for n in [1usize, 2, 5, 10, 16, 41] {
            let (x, w) = gauss_legendre(n);
            assert!((w.iter().sum::<f64>() - 2.0).abs() < 1e-14);
            for m in 0..(2 * n) {
                let s: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(m as i32)).sum();
                let exact = if m % 2 == 0 {
                    2.0 / (m as f64 + 1.0)
                } else {
                    0.0
                };
                assert!((s - exact).abs() < 1e-14, "n={n} m={m}: {s} vs {exact}");
            }
            assert!(x.windows(2).all(|p| p[0] < p[1]));
        }
        assert!(gauss_legendre(0).0.is_empty());
    }

    #[test]
    fn brent_finds_roots() {
        let r = brent(|x: f64| x.cos() - x, 0.0, 1.0, 1e-15, 100).unwrap();
        assert!((r - 0.739_085_133_215_160_6).abs() < 1e-15);
        let r = brent(|x: f64| x * x * x - 2.0, 3.0, 0.0, 0.0, 100).unwrap();
        assert!((r - 2f64.cbrt()).abs() < 1e-15);
        // Multiple root: slow but bracketed.
        let r = brent(|x: f64| (x - 1.0).powi(3), 0.0, 3.0, 1e-12, 200).unwrap();
        assert!((r - 1.0).abs() < 1e-4);
        assert!(matches!(
            brent(|x: f64| x * x + 1.0, -1.0, 1.0, 0.0, 50),
            Err(RootError::NotBracketed { .. })
        ));
        assert_eq!(
            brent(|_| f64::NAN, 0.0, 1.0, 0.0, 50),
            Err(RootError::NonFinite)
        );
        assert_eq!(brent(|x| x, 0.0, 1.0, 0.0, 50), Ok(0.0));
    }

    #[test]
    fn rk4_is_fourth_order() {
        let err = |n: usize| {
            let mut f = |_t: f64, y: &[f64; 1]| [y[0]];
            let h = 1.0 / n as f64;
            let mut y = [1.0];
            for i in 0..n {
                y = rk4_step(&mut f, i as f64 * h, &y, h);
            }
            (y[0] - 1f64.exp()).abs()
        };
        let ratio = err(20) / err(40);
        assert!((ratio - 16.0).abs() < 1.0, "convergence ratio {ratio}");
    }

    #[test]
    fn dormand_prince_solves_oscillator_and_growth() {
        // Harmonic oscillator over ten periods.
        let tau = 2.0 * std::f64::consts::PI;
        let opts = OdeOptions {
            rtol: 1e-12,
            atol: 1e-14,
            ..OdeOptions::default()
        };
        let y = integrate_ode(
            |_t, y: &[f64; 2]| [y[1], -y[0]],
            0.0,
            [1.0, 0.0],
            10.0 * tau,
            &opts,
        )
        .unwrap();
        assert!((y[0] - 1.0).abs() < 1e-9 && y[1].abs() < 1e-9, "{y:?}");
        // Backwards in time.
        let y = integrate_ode(|_t, y: &[f64; 1]| [y[0]], 1.0, [1f64.exp()], 0.0, &opts).unwrap();
        assert!((y[0] - 1.0).abs() < 1e-12);
        // Step limit reported, not panicked.
        let tight = OdeOptions {
            max_steps: 3,
            ..opts
        };
        assert!(matches!(
            integrate_ode(
                |_t, y: &[f64; 2]| [y[1], -y[0]],
                0.0,
                [1.0, 0.0],
                100.0,
                &tight
            ),
            Err(OdeError::MaxSteps { .. })
        ));
    }
}
