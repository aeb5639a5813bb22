//! The sensors as the vehicle's ECUs see them: wheel speeds with a
//! low-speed cut-off, brake pressure, and the radar's lead object, each with
//! seeded noise and quantised to the DBC resolution.

use serde::{Deserialize, Serialize};

use crate::rng::Rng;

/// Sensor parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorParams {
    /// Wheel speed sensors read 0 below this true speed, km/h (passive
    /// sensors lose their signal at low speed).
    pub wheel_cutoff_kph: f64,
    /// Standard deviation of wheel speed noise, km/h.
    pub wheel_noise_kph: f64,
    /// Relative scale error of each wheel (tyre radius), FL, FR, RL, RR.
    pub wheel_scale: [f64; 4],
    /// Standard deviation of pressure noise, Pa.
    pub pressure_noise_pa: f64,
    /// Standard deviation of radar distance noise, m.
    pub radar_noise_m: f64,
    /// Standard deviation of radar relative speed noise, m/s.
    pub radar_rel_noise_mps: f64,
    /// Radar range, m: beyond it no object is tracked.
    pub radar_range_m: f64,
    /// Probability that a radar frame reports no object, per frame.
    pub radar_dropout: f64,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            wheel_cutoff_kph: 3.0,
            wheel_noise_kph: 0.03,
            wheel_scale: [1.0; 4],
            pressure_noise_pa: 2000.0,
            radar_noise_m: 0.02,
            radar_rel_noise_mps: 0.02,
            radar_range_m: 150.0,
            radar_dropout: 0.0,
        }
    }
}

/// Rounds to a multiple of `lsb`.
pub fn quantise(x: f64, lsb: f64) -> f64 {
    (x / lsb).round() * lsb
}

/// What the radar reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadarReading {
    /// Object tracked.
    pub valid: bool,
    /// Distance, m.
    pub dist_m: f64,
    /// Lead speed minus own speed, m/s.
    pub v_rel_mps: f64,
}

/// The sensors, with their noise stream.
#[derive(Debug, Clone)]
pub struct Sensors {
    params: SensorParams,
    rng: Rng,
}

impl Sensors {
    /// Sensors drawing noise from `rng`.
    pub fn new(params: SensorParams, rng: Rng) -> Self {
        Self { params, rng }
    }

    /// The four wheel speeds for a true speed of `v_mps`, km/h, at 0.01 km/h
    /// and within 0..81.9.
    pub fn wheel_speeds_kph(&mut self, v_mps: f64) -> [f64; 4] {
        let v_kph = v_mps.abs() * 3.6;
        let mut out = [0.0; 4];
        for (o, scale) in out.iter_mut().zip(self.params.wheel_scale) {
            let noise = self.rng.normal(self.params.wheel_noise_kph);
            *o = if v_kph < self.params.wheel_cutoff_kph {
                0.0
            } else {
                quantise((v_kph * scale + noise).clamp(0.0, 81.9), 0.01)
            };
        }
        out
    }

    /// The brake pressure for a true `p_pa`, MPa at 0.001 within 0..25.
    pub fn pressure_mpa(&mut self, p_pa: f64) -> f64 {
        let noise = self.rng.normal(self.params.pressure_noise_pa);
        quantise(((p_pa + noise) / 1e6).clamp(0.0, 25.0), 0.001)
    }

    /// The radar's report of a lead vehicle `gap_m` ahead, closing at
    /// `v_rel_mps` (None: no lead vehicle at all).
    pub fn radar(&mut self, lead: Option<(f64, f64)>) -> RadarReading {
        let dropout = self.rng.chance(self.params.radar_dropout);
        let n_d = self.rng.normal(self.params.radar_noise_m);
        let n_v = self.rng.normal(self.params.radar_rel_noise_mps);
        match lead {
            Some((gap, v_rel)) if !dropout && gap >= 0.0 && gap <= self.params.radar_range_m => {
                RadarReading {
                    valid: true,
                    dist_m: quantise((gap + n_d).clamp(0.0, 250.0), 0.01),
                    v_rel_mps: quantise((v_rel + n_v).clamp(-100.0, 100.0), 0.01),
                }
            }
            _ => RadarReading {
                valid: false,
                dist_m: 0.0,
                v_rel_mps: 0.0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> SensorParams {
        SensorParams {
            wheel_noise_kph: 0.0,
            pressure_noise_pa: 0.0,
            radar_noise_m: 0.0,
            radar_rel_noise_mps: 0.0,
            ..SensorParams::default()
        }
    }

    #[test]
    fn wheel_speed_resolution_and_cut_off() {
        let mut s = Sensors::new(quiet(), Rng::new(1, 0));
        // 0.01 km/h resolution.
        let w = s.wheel_speeds_kph(12.3456 / 3.6);
        assert!(w.iter().all(|&x| (x - 12.35).abs() < 1e-9), "{w:?}");
        // Below the 3 km/h cut-off the sensors read 0; just above, the speed.
        assert_eq!(s.wheel_speeds_kph(2.99 / 3.6), [0.0; 4]);
        assert!((s.wheel_speeds_kph(3.01 / 3.6)[0] - 3.01).abs() < 1e-9);
        // Rolling backwards reads as a speed; above the DBC range saturates.
        assert!((s.wheel_speeds_kph(-10.0 / 3.6)[2] - 10.0).abs() < 1e-9);
        assert_eq!(s.wheel_speeds_kph(200.0), [81.9; 4]);
        let mut n = Sensors::new(SensorParams::default(), Rng::new(1, 0));
        let w = n.wheel_speeds_kph(30.0 / 3.6);
        assert!(w.iter().all(|x| (x - 30.0).abs() < 0.2) && w[0] != w[1]);
        for x in w {
            assert!(
                ((x * 100.0).round() - x * 100.0).abs() < 1e-6,
                "on the 0.01 grid"
            );
        }
    }

    #[test]
    fn pressure_and_radar_resolution_range_and_dropouts() {
        let mut s = Sensors::new(quiet(), Rng::new(1, 0));
        assert!((s.pressure_mpa(1.23456e6) - 1.235).abs() < 1e-9);
        assert_eq!(s.pressure_mpa(-1.0), 0.0);
        let r = s.radar(Some((40.123, -8.333)));
        assert!(r.valid && (r.dist_m - 40.12).abs() < 1e-9 && (r.v_rel_mps + 8.33).abs() < 1e-9);
        assert!(!s.radar(Some((151.0, 0.0))).valid, "out of range");
        assert!(!s.radar(None).valid);
        let mut d = Sensors::new(
            SensorParams {
                radar_dropout: 0.5,
                ..quiet()
            },
            Rng::new(3, 0),
        );
        let valid = (0..2000)
            .filter(|_| d.radar(Some((40.0, 0.0))).valid)
            .count();
        assert!((800..1200).contains(&valid), "{valid}");
    }
}
