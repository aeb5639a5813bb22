//! The car's side of the brake: deceleration per MPa, and the deceleration
//! with the brake off, from the logs of ordinary stops (passive: months of
//! drives fit better than one, no special run).
//!
//! Each control cycle gives one sample: the deceleration the wheels show
//! over the two neighbouring cycles (a central difference over 200 ms,
//! which the pressure at the middle cycle matches while it changes
//! linearly), against the measured pressure. Samples are refused below
//! 2 m/s (the wheel sensors read 0 below 3 km/h and are coarse above it),
//! with the pedal or the accelerator pressed, with an input stale, and
//! where the deceleration changes faster than `JERK_MAX_MPS3` (the
//! difference there smears a transient; Autoware's map calibrator rejects
//! by jerk for the same reason).
//!
//! The fit: `decel = b p + c_j`, one `b` for all, one offset per stretch of
//! consecutive samples (a stop, on its own grade and load), by least
//! squares; the interval of `b` from its residuals, widened by their lag-1
//! autocorrelation as in [`super::fit`]. The brake-off deceleration is the
//! median of the offsets: what the logs' roads gave.

use felbrake::record::CycleJson;

/// Slowest speed a sample is taken at, m/s.
pub const V_MIN_MPS: f64 = 2.0;
/// Fastest change of deceleration a sample is taken at, m/s^3.
pub const JERK_MAX_MPS3: f64 = 3.0;

/// One sample: its stretch, the pressure, MPa, and the deceleration, m/s^2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Stretch of consecutive samples it belongs to.
    pub stretch: usize,
    /// Measured pressure, MPa.
    pub p_mpa: f64,
    /// Deceleration, m/s^2 (positive slowing).
    pub a_mps2: f64,
}

/// What one cycle record gives, before the neighbours are looked at.
#[derive(Debug, Clone, Copy)]
struct Point {
    t_s: f64,
    v_mps: Option<f64>,
    p_mpa: Option<f64>,
    usable: bool,
}

fn point(c: &CycleJson) -> Point {
    let driver_off = c.driver_brake_pedal == Some(false)
        && c.driver_accel_pct
            .is_some_and(|a| a.is_finite() && a <= 5.0);
    Point {
        t_s: c.t_mono_ns as f64 * 1e-9,
        v_mps: c
            .v_actual_mps
            .filter(|v| v.is_finite() && c.fresh_wheel_speeds),
        p_mpa: c
            .brake_pressure_pa
            .filter(|p| p.is_finite() && c.fresh_brake_pressure)
            .map(|p| p * 1e-6),
        usable: driver_off && c.io_fault.is_none(),
    }
}

/// The samples of a sequence of cycle records; stretches numbered from
/// `first_stretch`.
pub fn samples_of(cycles: &[CycleJson], first_stretch: usize) -> Vec<Sample> {
    let pts: Vec<Point> = cycles.iter().map(point).collect();
    // The deceleration at each cycle with both neighbours usable.
    let decel = |k: usize| -> Option<f64> {
        let (a, b) = (pts.get(k.checked_sub(1)?)?, pts.get(k + 1)?);
        let (va, vb) = (a.v_mps?, b.v_mps?);
        let dt = b.t_s - a.t_s;
        (va >= V_MIN_MPS && vb >= V_MIN_MPS && dt > 0.0 && dt < 0.5).then(|| -(vb - va) / dt)
    };
    let mut out = Vec::new();
    let mut stretch = first_stretch;
    let mut last_k = None::<usize>;
    for k in 0..pts.len() {
        let (Some(a), Some(p)) = (decel(k), pts[k].p_mpa) else {
            continue;
        };
        let smooth = match (k.checked_sub(2).and_then(decel), decel(k + 2)) {
            (Some(before), Some(after)) => {
                let dt = pts[k + 1].t_s - pts[k - 1].t_s;
                ((after - before) / (2.0 * dt)).abs() <= JERK_MAX_MPS3
            }
            _ => false,
        };
        let neighbours_ok = pts[k - 1].usable && pts[k].usable && pts[k + 1].usable;
        if !(smooth && neighbours_ok) {
            continue;
        }
        if last_k.is_some_and(|l| k > l + 3) {
            stretch += 1;
        }
        last_k = Some(k);
        out.push(Sample {
            stretch,
            p_mpa: p,
            a_mps2: a,
        });
    }
    out
}

/// The fitted car side of the brake.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DecelFit {
    /// Deceleration per MPa, m/s^2.
    pub decel_per_mpa: f64,
    /// Half-width of its 95 % interval.
    pub decel_per_mpa_ci95: f64,
    /// Deceleration with the brake off: the median of the stretches'
    /// offsets, m/s^2.
    pub decel_off_mps2: f64,
    /// Every stretch's offset, m/s^2.
    pub offsets_mps2: Vec<f64>,
    /// Samples used.
    pub samples: usize,
    /// RMS of the residuals, m/s^2.
    pub rms_mps2: f64,
}

/// Fits `samples`; `None` with fewer than 20 samples or no spread of
/// pressure within a stretch.
pub fn fit(samples: &[Sample]) -> Option<DecelFit> {
    if samples.len() < 20 {
        return None;
    }
    let n_stretch = samples.iter().map(|s| s.stretch).max()? + 1;
    let mut sums = vec![(0.0, 0.0, 0usize); n_stretch];
    for s in samples {
        let e = &mut sums[s.stretch];
        e.0 += s.p_mpa;
        e.1 += s.a_mps2;
        e.2 += 1;
    }
    let mean = |j: usize| {
        let (p, a, n) = sums[j];
        (p / n.max(1) as f64, a / n.max(1) as f64)
    };
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for s in samples {
        let (pm, am) = mean(s.stretch);
        sxy += (s.p_mpa - pm) * (s.a_mps2 - am);
        sxx += (s.p_mpa - pm).powi(2);
    }
    if sxx <= 1e-9 {
        return None;
    }
    let b = sxy / sxx;
    let offsets: Vec<f64> = (0..n_stretch)
        .filter(|j| sums[*j].2 > 0)
        .map(|j| {
            let (pm, am) = mean(j);
            am - b * pm
        })
        .collect();
    let resid: Vec<f64> = samples
        .iter()
        .map(|s| {
            let (pm, am) = mean(s.stretch);
            (s.a_mps2 - am) - b * (s.p_mpa - pm)
        })
        .collect();
    let sse: f64 = resid.iter().map(|r| r * r).sum();
    let dof = samples.len().saturating_sub(offsets.len() + 1).max(1);
    let widen = super::fit::widening(super::fit::lag1(&resid));
    let mut sorted = offsets.clone();
    sorted.sort_by(f64::total_cmp);
    Some(DecelFit {
        decel_per_mpa: b,
        decel_per_mpa_ci95: 1.96 * (sse / dof as f64 / sxx).sqrt() * widen,
        decel_off_mps2: sorted[sorted.len() / 2],
        offsets_mps2: offsets,
        samples: samples.len(),
        rms_mps2: (sse / samples.len() as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_gain_for_all_an_offset_per_stretch() {
        // Two stops on different grades: b = 0.9, offsets 0.1 and 0.5.
        let mut s = Vec::new();
        for (j, c) in [(0, 0.1), (1, 0.5)] {
            for k in 0..40 {
                let p = 0.5 + 0.05 * f64::from(k);
                let wobble = if k % 2 == 0 { 0.01 } else { -0.01 };
                s.push(Sample {
                    stretch: j,
                    p_mpa: p,
                    a_mps2: 0.9 * p + c + wobble,
                });
            }
        }
        let f = fit(&s).unwrap();
        assert!((f.decel_per_mpa - 0.9).abs() < 0.01, "{f:?}");
        assert!((f.offsets_mps2[0] - 0.1).abs() < 0.02 && (f.offsets_mps2[1] - 0.5).abs() < 0.02);
        assert!(f.decel_per_mpa_ci95 > 0.0 && f.decel_per_mpa_ci95 < 0.05);
    }

    #[test]
    fn too_few_or_constant_pressure_is_no_fit() {
        let s = |p| Sample {
            stretch: 0,
            p_mpa: p,
            a_mps2: 1.0,
        };
        assert!(fit(&[s(1.0); 10]).is_none());
        assert!(fit(&[s(1.0); 30]).is_none());
    }
}
