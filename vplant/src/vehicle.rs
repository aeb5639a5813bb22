//! Longitudinal dynamics of the car (paper, section 4 and Figure 12):
//! `M dv/dt = F_drive - F_brake - F_roll - F_aero - M g sin(theta)`,
//! with static friction at standstill.
//!
//! Speed is signed: on a grade with the brake released the car may roll
//! backwards. Brake and rolling resistance always oppose the motion; at rest
//! they hold the car as long as the other forces do not exceed them.

use serde::{Deserialize, Serialize};

/// Gravity, m/s^2 (the paper's 1 G).
pub const G_MPS2: f64 = controller::G_MPS2;
/// Mass of one occupant, kg.
pub const OCCUPANT_KG: f64 = 75.0;

/// The car.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Kerb mass, kg.
    pub mass_kg: f64,
    /// Occupants, 75 kg each.
    pub occupants: u32,
    /// Extra load, kg (the paper's +200 kg).
    pub added_mass_kg: f64,
    /// Rolling resistance coefficient.
    pub c_rr: f64,
    /// Drag area C_d A, m^2.
    pub cd_a_m2: f64,
    /// Air density, kg/m^3.
    pub air_density_kg_m3: f64,
    /// Brake force per brake pressure, N/Pa: cylinder areas, pad friction,
    /// disc and tyre radii together, for the nominal pads.
    pub brake_gain_n_per_pa: f64,
    /// Pad friction relative to nominal (the sweep varies it +-25 %).
    pub pad_mu_scale: f64,
    /// Tyre-road friction coefficient: the brake force cannot exceed
    /// `tyre_mu M g cos(theta)`.
    pub tyre_mu: f64,
    /// Speed at the start, km/h.
    pub v0_kph: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass_kg: 1300.0,
            occupants: 1,
            added_mass_kg: 0.0,
            c_rr: 0.015,
            cd_a_m2: 0.7,
            air_density_kg_m3: 1.2,
            brake_gain_n_per_pa: 1.35e-3,
            pad_mu_scale: 1.0,
            tyre_mu: 0.9,
            v0_kph: 30.0,
        }
    }
}

impl VehicleParams {
    /// Total mass, kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.mass_kg + f64::from(self.occupants) * OCCUPANT_KG + self.added_mass_kg
    }
}

/// Engine drive force.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case", deny_unknown_fields)]
pub enum Drive {
    /// Clutch disengaged: no drive force (the paper's step 2).
    #[default]
    Cut,
    /// The drive force that holds `v_ref_kph` on this road is kept
    /// throughout (the paper's step 1).
    Held {
        /// Speed whose steady-state force is held, km/h.
        v_ref_kph: f64,
    },
}

/// The road.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Road {
    /// Grade, %: positive uphill, negative downhill (the paper's 3 %
    /// downgrade is -3).
    pub grade_pct: f64,
}

impl Road {
    fn theta(&self) -> f64 {
        (self.grade_pct / 100.0).atan()
    }
}

/// The forces of one step, N (signs: positive pushes forward).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Forces {
    /// Engine.
    pub drive_n: f64,
    /// Brake force available from the pressure (magnitude).
    pub brake_n: f64,
    /// Rolling resistance (magnitude).
    pub roll_n: f64,
    /// Aerodynamic drag (signed, against the motion).
    pub aero_n: f64,
    /// Gravity along the road (signed: negative uphill).
    pub grade_n: f64,
}

/// Position, speed and acceleration of the car.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// Position along the road, m.
    pub x_m: f64,
    /// Speed, m/s (negative when rolling backwards).
    pub v_mps: f64,
    /// Acceleration of the last step, m/s^2.
    pub a_mps2: f64,
}

/// The car on its road.
#[derive(Debug, Clone)]
pub struct Vehicle {
    params: VehicleParams,
    road: Road,
    mass_kg: f64,
    drive_n: f64,
    motion: Motion,
}

impl Vehicle {
    /// The car at the start of a run, at `v0_kph`.
    pub fn new(params: VehicleParams, road: Road, drive: Drive) -> Self {
        let mass_kg = params.total_mass_kg();
        let mut v = Self {
            params,
            road,
            mass_kg,
            drive_n: 0.0,
            motion: Motion {
                x_m: 0.0,
                v_mps: params.v0_kph / 3.6,
                a_mps2: 0.0,
            },
        };
        if let Drive::Held { v_ref_kph } = drive {
            let v_ref = v_ref_kph / 3.6;
            let f = v.resistances(v_ref);
            v.drive_n = f.roll_n - f.aero_n - f.grade_n;
        }
        v
    }

    /// Total mass, kg.
    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }
    /// The engine force held, N.
    pub fn drive_n(&self) -> f64 {
        self.drive_n
    }
    /// Position, speed and acceleration.
    pub fn motion(&self) -> Motion {
        self.motion
    }
    /// The parameters.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// Rolling, aero and grade forces at speed `v_mps`, without the brake.
    pub fn resistances(&self, v_mps: f64) -> Forces {
        let theta = self.road.theta();
        let normal = self.mass_kg * G_MPS2 * theta.cos();
        Forces {
            drive_n: self.drive_n,
            brake_n: 0.0,
            roll_n: self.params.c_rr * normal,
            aero_n: -0.5
                * self.params.air_density_kg_m3
                * self.params.cd_a_m2
                * v_mps
                * v_mps.abs(),
            grade_n: -self.mass_kg * G_MPS2 * theta.sin(),
        }
    }

    /// The brake force pressure `p_pa` gives, limited by the tyres, N.
    pub fn brake_force_n(&self, p_pa: f64) -> f64 {
        let theta = self.road.theta();
        let tyre = self.params.tyre_mu * self.mass_kg * G_MPS2 * theta.cos();
        (p_pa.max(0.0) * self.params.brake_gain_n_per_pa * self.params.pad_mu_scale).min(tyre)
    }

    /// Advances by `dt_s` with brake pressure `p_pa`.
    pub fn step(&mut self, p_pa: f64, dt_s: f64) -> Forces {
        let v = self.motion.v_mps;
        let mut f = self.resistances(v);
        f.brake_n = self.brake_force_n(p_pa);
        let free = f.drive_n + f.aero_n + f.grade_n; // all but the friction forces
        let friction = f.brake_n + f.roll_n;
        let a = if v == 0.0 {
            // Static friction holds while it can.
            if free.abs() <= friction {
                0.0
            } else {
                (free - friction * free.signum()) / self.mass_kg
            }
        } else {
            (free - friction * v.signum()) / self.mass_kg
        };
        let mut v_next = v + a * dt_s;
        // Friction stops the car; it does not push it backwards.
        if v != 0.0 && v_next.signum() != v.signum() {
            v_next = 0.0;
        }
        self.motion.x_m += 0.5 * (v + v_next) * dt_s;
        self.motion.a_mps2 = (v_next - v) / dt_s;
        self.motion.v_mps = v_next;
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    fn car(v0_kph: f64, grade_pct: f64, drive: Drive) -> Vehicle {
        Vehicle::new(
            VehicleParams {
                v0_kph,
                ..VehicleParams::default()
            },
            Road { grade_pct },
            drive,
        )
    }

    #[test]
    fn coasting_deceleration_matches_the_resistance_forces() {
        let mut c = car(50.0, 0.0, Drive::Cut);
        let v = 50.0 / 3.6;
        let m = c.mass_kg();
        let expect = (0.015 * m * G_MPS2 + 0.5 * 1.2 * 0.7 * v * v) / m;
        c.step(0.0, DT);
        assert!(
            (-c.motion().a_mps2 - expect).abs() < 1e-3 * expect,
            "{}",
            c.motion().a_mps2
        );
        // On a 3 % downgrade gravity outweighs rolling resistance at low speed.
        let mut d = car(5.0, -3.0, Drive::Cut);
        d.step(0.0, DT);
        assert!(d.motion().a_mps2 > 0.0);
    }

    #[test]
    fn held_drive_keeps_the_reference_speed() {
        let mut c = car(30.0, 0.0, Drive::Held { v_ref_kph: 30.0 });
        for _ in 0..10_000 {
            c.step(0.0, DT);
        }
        assert!((c.motion().v_mps - 30.0 / 3.6).abs() < 1e-6);
    }

    /// A constant brake force F stops a car from v0 in v0^2 / (2 F / M) when
    /// nothing else acts.
    #[test]
    fn constant_brake_force_gives_the_analytic_stopping_distance() {
        let params = VehicleParams {
            v0_kph: 30.0,
            c_rr: 0.0,
            cd_a_m2: 0.0,
            ..VehicleParams::default()
        };
        let mut c = Vehicle::new(params, Road::default(), Drive::Cut);
        let p = 2.0e6;
        let f = c.brake_force_n(p);
        let v0 = 30.0 / 3.6;
        let expect = v0 * v0 * c.mass_kg() / (2.0 * f);
        let mut steps = 0;
        while c.motion().v_mps > 0.0 && steps < 100_000 {
            c.step(p, DT);
            steps += 1;
        }
        let x = c.motion().x_m;
        assert!(((x - expect) / expect).abs() < 0.01, "{x} vs {expect}");
        assert_eq!(c.motion().v_mps, 0.0, "stops, does not reverse");
    }

    #[test]
    fn standstill_holds_while_the_brake_can_and_rolls_otherwise() {
        // 3 % downgrade: gravity 0.03 M g against rolling 0.015 M g.
        let mut c = car(0.0, -3.0, Drive::Cut);
        let m = c.mass_kg();
        let needed = m * G_MPS2 * (0.03f64.atan().sin() - 0.015 * 0.03f64.atan().cos());
        let p_hold = 1.1 * needed / c.params().brake_gain_n_per_pa;
        for _ in 0..2000 {
            c.step(p_hold, DT);
        }
        assert_eq!(c.motion().v_mps, 0.0);
        assert_eq!(c.motion().x_m, 0.0);
        let p_weak = 0.9 * needed / c.params().brake_gain_n_per_pa;
        for _ in 0..2000 {
            c.step(p_weak, DT);
        }
        assert!(c.motion().v_mps > 0.0 && c.motion().x_m > 0.0, "rolls down");
        // Uphill with the brake off, it rolls backwards.
        let mut u = car(0.0, 5.0, Drive::Cut);
        for _ in 0..1000 {
            u.step(0.0, DT);
        }
        assert!(u.motion().v_mps < 0.0);
    }

    #[test]
    fn brake_force_is_limited_by_the_tyres() {
        let c = car(30.0, 0.0, Drive::Cut);
        let max = 0.9 * c.mass_kg() * G_MPS2;
        assert!((c.brake_force_n(1e9) - max).abs() < 1e-6);
        assert_eq!(c.brake_force_n(-5.0), 0.0);
    }
}
