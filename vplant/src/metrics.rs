//! Metrics of the car's motion from its ground truth: closest gap, when it
//! came to rest, peak deceleration and peak jerk (from 10 ms averages of the
//! acceleration, so that the integration step does not show as jerk).

use serde::Serialize;

use crate::ecu::Truth;

/// Running motion metrics.
#[derive(Debug, Clone)]
pub struct MotionMetrics {
    window: u32,
    acc_sum: f64,
    acc_n: u32,
    a10_prev: Option<f64>,
    /// Smallest gap to the lead vehicle, m.
    pub min_gap_m: f64,
    /// Time since which the car is at rest, s.
    pub stopped_since_s: Option<f64>,
    /// Largest deceleration after braking began, m/s^2.
    pub peak_decel_mps2: f64,
    /// Largest jerk while moving after braking began, m/s^3.
    pub peak_jerk_mps3: f64,
    /// The car moved at some point.
    pub moved: bool,
}

/// The motion metrics of a finished run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotionSummary {
    /// Smallest gap, m.
    pub min_gap_m: f64,
    /// Largest deceleration, m/s^2.
    pub peak_decel_mps2: f64,
    /// Largest jerk, m/s^3.
    pub peak_jerk_mps3: f64,
}

impl MotionMetrics {
    /// Metrics for a plant stepping every `step_ns`.
    pub fn new(step_ns: u64) -> Self {
        Self {
            window: (10_000_000 / step_ns.max(1)).max(1) as u32,
            acc_sum: 0.0,
            acc_n: 0,
            a10_prev: None,
            min_gap_m: f64::INFINITY,
            stopped_since_s: None,
            peak_decel_mps2: 0.0,
            peak_jerk_mps3: 0.0,
            moved: false,
        }
    }

    /// Takes one step's truth; deceleration and jerk count only once
    /// `braking` has begun.
    pub fn observe(&mut self, t: &Truth, braking: bool) {
        self.min_gap_m = self.min_gap_m.min(t.gap_m);
        if t.v_mps == 0.0 {
            self.stopped_since_s.get_or_insert(t.t_s);
        } else {
            self.stopped_since_s = None;
            self.moved = true;
        }
        self.acc_sum += t.a_mps2;
        self.acc_n += 1;
        if self.acc_n >= self.window {
            let a10 = self.acc_sum / f64::from(self.acc_n);
            if braking {
                self.peak_decel_mps2 = self.peak_decel_mps2.max(-a10);
                if let Some(prev) = self.a10_prev
                    && t.v_mps.abs() > 0.1
                {
                    self.peak_jerk_mps3 = self.peak_jerk_mps3.max(((a10 - prev) / 0.01).abs());
                }
            }
            self.a10_prev = Some(a10);
            self.acc_sum = 0.0;
            self.acc_n = 0;
        }
    }

    /// At rest for at least `hold_s` at `t_s`.
    pub fn at_rest_for(&self, t_s: f64, hold_s: f64) -> bool {
        self.stopped_since_s.is_some_and(|s| t_s - s >= hold_s)
    }

    /// The figures so far.
    pub fn summary(&self) -> MotionSummary {
        MotionSummary {
            min_gap_m: self.min_gap_m,
            peak_decel_mps2: self.peak_decel_mps2,
            peak_jerk_mps3: self.peak_jerk_mps3,
        }
    }
}

impl Truth {
    /// Header of the ground-truth CSV.
    pub const CSV_HEADER: &'static str =
        "t_s,x_m,v_mps,a_mps2,p_brake_pa,f_brake_n,i_applied_a,gap_m,v_lead_mps";

    /// One row of the ground-truth CSV (shortest exact representation).
    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{}",
            self.t_s,
            self.x_m,
            self.v_mps,
            self.a_mps2,
            self.p_brake_pa,
            self.f_brake_n,
            self.i_applied_a,
            self.gap_m,
            self.v_lead_mps
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_deceleration_has_no_jerk_and_a_known_peak() {
        let mut m = MotionMetrics::new(1_000_000);
        for k in 0..1000 {
            let t = Truth {
                t_s: f64::from(k) * 1e-3,
                v_mps: 10.0 - f64::from(k) * 2e-3,
                a_mps2: -2.0,
                gap_m: 50.0 - f64::from(k) * 0.01,
                ..Truth::default()
            };
            m.observe(&t, true);
        }
        let s = m.summary();
        assert!((s.peak_decel_mps2 - 2.0).abs() < 1e-12);
        assert!(s.peak_jerk_mps3 < 1e-9);
        assert!((s.min_gap_m - 40.01).abs() < 1e-9);
        assert!(m.stopped_since_s.is_none() && m.moved);
    }
}
