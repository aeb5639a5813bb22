//! The fit: least squares of the measured pressure against the model
//! ([`super::model`]) over every run at once. The gain in closed form for
//! each shape; the five shape parameters by Nelder-Mead from four starts
//! spread over the ranges a brake can have, then restarted from the best
//! (the simplex may stall on a ridge; a restart is the usual cure).
//! Confidence intervals from the Jacobian at the optimum,
//! `sigma^2 (J^T J)^-1`, widened by the residuals' lag-1 autocorrelation
//! (samples 10 ms apart are not independent: the effective count is
//! `n (1 - rho) / (1 + rho)`).

use nalgebra::{DMatrix, DVector};

use super::model::{CurrentTrace, Shape, sample, unit_response};

/// One run's data: the applied current and the measured pressure.
#[derive(Debug, Clone)]
pub struct Run {
    /// The current the brake unit applied (from the commands sent).
    pub input: CurrentTrace,
    /// Pressure samples: time, s, and pressure, Pa.
    pub samples: Vec<(f64, f64)>,
}

/// The fitted actuator.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Fit {
    /// The shape.
    pub shape: Shape,
    /// Static gain, Pa per A.
    pub gain_pa_per_a: f64,
    /// Half-widths of the 95 % intervals: centre, width (A), gain (Pa/A),
    /// dead time, rise and fall time constants (s).
    pub ci95: [f64; 6],
    /// RMS of the residuals, Pa.
    pub rms_pa: f64,
    /// Samples fitted.
    pub samples: usize,
    /// Lag-1 autocorrelation of the residuals.
    pub rho: f64,
    /// Error evaluations the search took.
    pub evaluations: usize,
}

fn shape_of(v: &[f64; 5]) -> Shape {
    Shape {
        centre_a: v[0],
        width_a: v[1].abs(),
        dead_time_s: v[2].abs(),
        tau_rise_s: v[3].exp(),
        tau_fall_s: v[4].exp(),
    }
}

/// The unit responses at the samples of every run, into `at`.
fn responses(shape: &Shape, runs: &[Run], buf: &mut Vec<f64>, at: &mut Vec<f64>) {
    at.clear();
    for r in runs {
        unit_response(shape, &r.input, buf);
        at.extend(r.samples.iter().map(|(t, _)| sample(buf, r.input.t0_s, *t)));
    }
}

struct Problem<'a> {
    runs: &'a [Run],
    measured: Vec<f64>,
    buf: Vec<f64>,
    at: Vec<f64>,
    evaluations: usize,
}

impl Problem<'_> {
    /// The residual sum of squares at `shape` with its best gain, and that gain.
    fn error(&mut self, shape: &Shape) -> (f64, f64) {
        self.evaluations += 1;
        responses(shape, self.runs, &mut self.buf, &mut self.at);
        let xy: f64 = self.at.iter().zip(&self.measured).map(|(x, y)| x * y).sum();
        let xx: f64 = self.at.iter().map(|x| x * x).sum();
        let gain = if xx > 0.0 { (xy / xx).max(0.0) } else { 0.0 };
        let sse = self
            .at
            .iter()
            .zip(&self.measured)
            .map(|(x, y)| (y - gain * x).powi(2))
            .sum();
        (sse, gain)
    }
}

/// Nelder-Mead from `x0` with initial steps `step`.
// Indexed loops: vector arithmetic on five coordinates reads best so.
#[allow(clippy::needless_range_loop)]
fn nelder_mead(
    f: &mut impl FnMut(&[f64; 5]) -> f64,
    x0: [f64; 5],
    step: [f64; 5],
    iters: usize,
) -> ([f64; 5], f64) {
    let mut s: Vec<([f64; 5], f64)> = (0..=5)
        .map(|k| {
            let mut x = x0;
            if k > 0 {
                x[k - 1] += step[k - 1];
            }
            (x, f(&x))
        })
        .collect();
    for _ in 0..iters {
        s.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (best, worst) = (s[0].1, s[5].1);
        if worst - best <= 1e-12 * best.abs().max(1e-30) {
            break;
        }
        let mut c = [0.0; 5];
        for (x, _) in &s[..5] {
            for i in 0..5 {
                c[i] += x[i] / 5.0;
            }
        }
        let along = |t: f64| -> [f64; 5] {
            let mut p = [0.0; 5];
            for i in 0..5 {
                p[i] = c[i] + t * (s[5].0[i] - c[i]);
            }
            p
        };
        let r = along(-1.0);
        let fr = f(&r);
        if fr < s[0].1 {
            let e = along(-2.0);
            let fe = f(&e);
            s[5] = if fe < fr { (e, fe) } else { (r, fr) };
        } else if fr < s[4].1 {
            s[5] = (r, fr);
        } else {
            let k = if fr < s[5].1 { along(-0.5) } else { along(0.5) };
            let fk = f(&k);
            if fk < fr.min(s[5].1) {
                s[5] = (k, fk);
            } else {
                let b = s[0].0;
                for p in s.iter_mut().skip(1) {
                    for i in 0..5 {
                        p.0[i] = b[i] + 0.5 * (p.0[i] - b[i]);
                    }
                    p.1 = f(&p.0);
                }
            }
        }
    }
    s.sort_by(|a, b| a.1.total_cmp(&b.1));
    s[0]
}

/// Why a fit could not be made.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// Too few pressure samples, or no current above zero.
    #[error(
        "too little data to fit: {0} pressure samples (at least 200, over currents that build pressure)"
    )]
    TooLittle(usize),
}

/// Fits the model to `runs`.
pub fn fit(runs: &[Run]) -> Result<Fit, FitError> {
    let measured: Vec<f64> = runs
        .iter()
        .flat_map(|r| r.samples.iter().map(|(_, p)| *p))
        .collect();
    let excited = runs.iter().any(|r| r.input.i_a.iter().any(|i| *i > 0.0));
    if measured.len() < 200 || !excited {
        return Err(FitError::TooLittle(measured.len()));
    }
    let mut pb = Problem {
        runs,
        measured,
        buf: Vec::new(),
        at: Vec::new(),
        evaluations: 0,
    };
    let mut f = |v: &[f64; 5]| pb.error(&shape_of(v)).0;
    let step = [0.1, 0.1, 0.02, 0.4, 0.4];
    let mut best = ([0.0; 5], f64::INFINITY);
    for centre in [0.2, 0.45] {
        for dead in [0.03, 0.08] {
            let x0 = [centre, 0.3, dead, 0.15_f64.ln(), 0.15_f64.ln()];
            let r = nelder_mead(&mut f, x0, step, 300);
            if r.1 < best.1 {
                best = r;
            }
        }
    }
    let small = [0.02, 0.02, 0.005, 0.1, 0.1];
    best = nelder_mead(&mut f, best.0, small, 400);
    let shape = shape_of(&best.0);
    let (sse, gain) = pb.error(&shape);
    let n = pb.measured.len();
    let residuals: Vec<f64> = {
        responses(&shape, runs, &mut pb.buf, &mut pb.at);
        pb.at
            .iter()
            .zip(&pb.measured)
            .map(|(x, y)| y - gain * x)
            .collect()
    };
    let rho = lag1(&residuals);
    let ci95 = intervals(&mut pb, &shape, gain, sse, rho);
    Ok(Fit {
        shape,
        gain_pa_per_a: gain,
        ci95,
        rms_pa: (sse / n as f64).sqrt(),
        samples: n,
        rho,
        evaluations: pb.evaluations,
    })
}

/// The model's pressure at every sample of `runs`, Pa.
pub fn predict(fit: &Fit, runs: &[Run]) -> Vec<f64> {
    let (mut buf, mut at) = (Vec::new(), Vec::new());
    responses(&fit.shape, runs, &mut buf, &mut at);
    at.iter().map(|x| x * fit.gain_pa_per_a).collect()
}

/// The lag-1 autocorrelation of residuals `r`, within +-0.99.
pub(super) fn lag1(r: &[f64]) -> f64 {
    let var: f64 = r.iter().map(|x| x * x).sum();
    if var <= 0.0 || r.len() < 3 {
        return 0.0;
    }
    let cov: f64 = r.windows(2).map(|w| w[0] * w[1]).sum();
    (cov / var).clamp(-0.99, 0.99)
}

/// How much wider an interval is than independent samples' would be, for
/// residuals of lag-1 autocorrelation `rho`: `sqrt((1 + rho) / (1 - rho))`
/// (the effective count is `n (1 - rho) / (1 + rho)`); 1 when negative.
pub(super) fn widening(rho: f64) -> f64 {
    let r = rho.max(0.0);
    ((1.0 + r) / (1.0 - r)).sqrt()
}

/// The 95 % half-widths from the Jacobian of the six parameters.
fn intervals(pb: &mut Problem<'_>, shape: &Shape, gain: f64, sse: f64, rho: f64) -> [f64; 6] {
    let q = [
        shape.centre_a,
        shape.width_a,
        gain,
        shape.dead_time_s,
        shape.tau_rise_s,
        shape.tau_fall_s,
    ];
    let h = [1e-3, 1e-3, gain * 1e-3, 5e-4, q[4] * 1e-2, q[5] * 1e-2];
    let n = pb.measured.len();
    let model_at = |q: &[f64; 6], pb: &mut Problem<'_>| -> Vec<f64> {
        let s = Shape {
            centre_a: q[0],
            width_a: q[1],
            dead_time_s: q[3],
            tau_rise_s: q[4],
            tau_fall_s: q[5],
        };
        responses(&s, pb.runs, &mut pb.buf, &mut pb.at);
        pb.at.iter().map(|x| x * q[2]).collect()
    };
    let mut j = DMatrix::<f64>::zeros(n, 6);
    for k in 0..6 {
        let (mut up, mut down) = (q, q);
        up[k] += h[k];
        down[k] -= h[k];
        let a = model_at(&up, pb);
        let b = model_at(&down, pb);
        for i in 0..n {
            j[(i, k)] = (a[i] - b[i]) / (2.0 * h[k]);
        }
    }
    let sigma2 = sse / (n.saturating_sub(6).max(1)) as f64;
    let widen = widening(rho);
    let jtj = j.transpose() * &j;
    let mut out = [f64::INFINITY; 6];
    if let Some(inv) = jtj.try_inverse() {
        let diag = DVector::from_iterator(6, (0..6).map(|k| inv[(k, k)]));
        for k in 0..6 {
            out[k] = 1.96 * (sigma2 * diag[k]).max(0.0).sqrt() * widen;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::identify::model::DT_S;

    /// A known actuator's response to a staircase, sampled every 10 ms.
    fn synthetic(shape: &Shape, gain: f64) -> Run {
        let levels = [0.0, 0.9, 0.3, 1.3, 0.8, 1.5, 0.6, 0.0, 1.1, 0.0];
        let mut i_a = Vec::new();
        for l in levels {
            i_a.extend(std::iter::repeat_n(l, 1500));
        }
        // A slow triangle for the two branches.
        i_a.extend((0..6000).map(|k| 1.5 * (1.0 - (k as f64 / 3000.0 - 1.0).abs())));
        let input = CurrentTrace { t0_s: 0.0, i_a };
        let mut y = Vec::new();
        unit_response(shape, &input, &mut y);
        let samples = (0..y.len() / 10)
            .map(|k| {
                let t = k as f64 * 10.0 * DT_S + 0.0031;
                (t, gain * sample(&y, 0.0, t))
            })
            .collect();
        Run { input, samples }
    }

    #[test]
    fn recovers_a_known_actuator() {
        let truth = Shape {
            centre_a: 0.35,
            width_a: 0.25,
            dead_time_s: 0.062,
            tau_rise_s: 0.21,
            tau_fall_s: 0.09,
        };
        let f = fit(&[synthetic(&truth, 3.3e6)]).unwrap();
        let s = f.shape;
        assert!((s.centre_a - 0.35).abs() < 0.005, "{f:?}");
        assert!((s.width_a - 0.25).abs() < 0.005, "{f:?}");
        assert!((s.dead_time_s - 0.062).abs() < 0.002, "{f:?}");
        assert!((s.tau_rise_s / 0.21 - 1.0).abs() < 0.02, "{f:?}");
        assert!((s.tau_fall_s / 0.09 - 1.0).abs() < 0.02, "{f:?}");
        assert!((f.gain_pa_per_a / 3.3e6 - 1.0).abs() < 0.01, "{f:?}");
        assert!(f.ci95.iter().all(|c| c.is_finite()));
    }

    #[test]
    fn refuses_a_run_without_pressure() {
        let run = Run {
            input: CurrentTrace {
                t0_s: 0.0,
                i_a: vec![0.0; 100],
            },
            samples: vec![(0.0, 0.0); 10],
        };
        assert!(matches!(fit(&[run]), Err(FitError::TooLittle(10))));
    }
}
