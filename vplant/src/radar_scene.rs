//! What a radar with track slots sees around the lead: the lead in a slot
//! of its own (moved to another slot when the radar reassigns it), and
//! other objects: cars in the next lanes, a parked car, a ghost the radar
//! scores low, a car that cuts in. Each object moves at its own speed
//! along the road and across it; its report is relative to our car.
//!
//! Only a vehicle profile whose lead is the radar's tracks reads this; for
//! felbrake's own message set (one lead object) it is ignored.

use serde::{Deserialize, Serialize};

use can_defs::profile::MAX_TRACKS;

/// The lead moves to `slot` at `at_s` (the radar drops its track in the
/// old slot and starts a new one).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlotChange {
    /// When, s.
    pub at_s: f64,
    /// The new slot.
    pub slot: u8,
}

/// One object other than the lead.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RadarObject {
    /// Its slot.
    pub slot: u8,
    /// Its distance ahead of our front bumper at the start, m.
    pub dist_m: f64,
    /// Its lateral offset from our axis at the start, m (left positive).
    pub lat_m: f64,
    /// Its speed along the road, km/h (0: parked).
    pub v_kph: f64,
    /// Its speed across the road from `move_at_s` on, m/s (toward our
    /// lane: the sign that brings `lat_m` to 0).
    pub lat_mps: f64,
    /// When it starts to move across, s.
    pub move_at_s: f64,
    /// Where it stops moving across, m (a cut-in ends in our lane).
    pub stop_lat_m: f64,
    /// The radar's score for it (a ghost scores low).
    pub score: f64,
    /// When it starts braking to a stop, s (a car that cut in stops
    /// behind the lead too).
    pub brake_at_s: f64,
    /// How hard it brakes, m/s^2.
    pub decel_mps2: f64,
    /// Reported from this time, s.
    pub from_s: f64,
    /// Until this time, s.
    pub until_s: f64,
}

impl Default for RadarObject {
    fn default() -> Self {
        Self {
            slot: 1,
            dist_m: 30.0,
            lat_m: 3.5,
            v_kph: 0.0,
            lat_mps: 0.0,
            move_at_s: 0.0,
            stop_lat_m: 0.0,
            score: 80.0,
            brake_at_s: f64::INFINITY,
            decel_mps2: 0.0,
            from_s: 0.0,
            until_s: f64::INFINITY,
        }
    }
}

impl RadarObject {
    /// Its position at `t_s`: distance along the road from our front
    /// bumper's start, lateral offset, and speed along the road (m/s).
    pub fn at(&self, t_s: f64) -> (f64, f64, f64) {
        let v0 = self.v_kph / 3.6;
        let (x, v) = if t_s <= self.brake_at_s || self.decel_mps2 <= 0.0 {
            (self.dist_m + v0 * t_s, v0)
        } else {
            let tb = (t_s - self.brake_at_s).min(v0 / self.decel_mps2);
            (
                self.dist_m + v0 * self.brake_at_s + v0 * tb - 0.5 * self.decel_mps2 * tb * tb,
                v0 - self.decel_mps2 * tb,
            )
        };
        let moving_s = (t_s - self.move_at_s).max(0.0);
        let lat = if self.lat_mps == 0.0 {
            self.lat_m
        } else {
            let toward = (self.stop_lat_m - self.lat_m).signum();
            let moved = self.lat_mps.abs() * moving_s;
            let travel = (self.stop_lat_m - self.lat_m).abs();
            self.lat_m + toward * moved.min(travel)
        };
        (x, lat, v)
    }
}

/// The radar's scene.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RadarScene {
    /// The lead's slot at the start.
    pub lead_slot: u8,
    /// The lead's lateral offset, m.
    pub lead_lat_m: f64,
    /// The lead's score.
    pub lead_score: Option<f64>,
    /// When the radar moves the lead to another slot.
    pub lead_slot_changes: Vec<SlotChange>,
    /// Everything else it tracks.
    pub objects: Vec<RadarObject>,
}

/// One slot's report now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackNow {
    /// Which object (0: the lead; k: `objects[k - 1]`).
    pub object: u16,
    /// Distance ahead of our front bumper, m.
    pub dist_m: f64,
    /// Lateral offset, m.
    pub lat_m: f64,
    /// Its speed minus ours, m/s.
    pub v_rel_mps: f64,
    /// The radar's score.
    pub score: f64,
}

impl RadarScene {
    /// Nothing but the lead in slot 0.
    pub fn is_plain(&self) -> bool {
        *self == Self::default()
    }

    /// The lead's slot at `t_s`.
    pub fn lead_slot_at(&self, t_s: f64) -> u8 {
        self.lead_slot_changes
            .iter()
            .filter(|c| c.at_s <= t_s)
            .fold(self.lead_slot, |_, c| c.slot)
    }

    /// Every slot's report at `t_s`: `lead` the lead's (noisy) distance and
    /// relative speed if the radar sees it, `x_m` and `v_mps` our car's
    /// position and speed. A slot two objects claim reports the nearer.
    pub fn tracks(
        &self,
        t_s: f64,
        lead: Option<(f64, f64)>,
        x_m: f64,
        v_mps: f64,
    ) -> [Option<TrackNow>; MAX_TRACKS] {
        let mut out = [None; MAX_TRACKS];
        let mut put = |slot: u8, t: TrackNow| {
            if let Some(s) = out.get_mut(usize::from(slot))
                && s.is_none_or(|o: TrackNow| t.dist_m < o.dist_m)
            {
                *s = Some(t);
            }
        };
        if let Some((dist_m, v_rel_mps)) = lead {
            put(
                self.lead_slot_at(t_s),
                TrackNow {
                    object: 0,
                    dist_m,
                    lat_m: self.lead_lat_m,
                    v_rel_mps,
                    score: self.lead_score.unwrap_or(80.0),
                },
            );
        }
        for (k, o) in self.objects.iter().enumerate() {
            if t_s < o.from_s || t_s >= o.until_s {
                continue;
            }
            let (x, lat, v) = o.at(t_s);
            let dist_m = x - x_m;
            if !(0.0..=200.0).contains(&dist_m) {
                continue;
            }
            put(
                o.slot,
                TrackNow {
                    object: u16::try_from(k + 1).unwrap_or(u16::MAX),
                    dist_m,
                    lat_m: lat,
                    v_rel_mps: v - v_mps,
                    score: o.score,
                },
            );
        }
        out
    }

    /// Checks the scene: slots within the radar's, finite values.
    pub fn validate(&self) -> Result<(), (String, String, &'static str)> {
        let slot_ok = |s: u8| usize::from(s) < MAX_TRACKS;
        if !slot_ok(self.lead_slot) {
            return Err((
                "radar.lead_slot".into(),
                self.lead_slot.to_string(),
                "must be below 32",
            ));
        }
        for c in &self.lead_slot_changes {
            if !slot_ok(c.slot) || !c.at_s.is_finite() {
                return Err((
                    "radar.lead_slot_changes".into(),
                    format!("{c:?}"),
                    "slot below 32 at a finite time",
                ));
            }
        }
        for (k, o) in self.objects.iter().enumerate() {
            let finite = [
                o.dist_m,
                o.lat_m,
                o.v_kph,
                o.lat_mps,
                o.move_at_s,
                o.stop_lat_m,
                o.score,
                o.decel_mps2,
                o.from_s,
            ]
            .iter()
            .all(|v| v.is_finite());
            if !slot_ok(o.slot)
                || !finite
                || o.until_s.is_nan()
                || o.brake_at_s.is_nan()
                || o.decel_mps2 < 0.0
            {
                return Err((
                    format!("radar.objects[{k}]"),
                    format!("{o:?}"),
                    "slot below 32 and finite values",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cut_in_moves_across_to_its_stop_and_the_nearer_object_wins_a_slot() {
        let s = RadarScene {
            objects: vec![
                RadarObject {
                    slot: 2,
                    dist_m: 20.0,
                    lat_m: 3.5,
                    v_kph: 36.0,
                    lat_mps: 1.0,
                    move_at_s: 1.0,
                    stop_lat_m: 0.0,
                    ..RadarObject::default()
                },
                RadarObject {
                    slot: 2,
                    dist_m: 50.0,
                    ..RadarObject::default()
                },
            ],
            ..RadarScene::default()
        };
        let t = s.tracks(2.0, Some((40.0, -5.0)), 15.0, 10.0);
        let lead = t[0].unwrap();
        assert_eq!((lead.object, lead.dist_m), (0, 40.0));
        let c = t[2].unwrap();
        assert_eq!(c.object, 1);
        assert!((c.dist_m - (20.0 + 20.0 - 15.0)).abs() < 1e-12);
        assert!((c.lat_m - 2.5).abs() < 1e-12);
        assert!((s.tracks(9.0, None, 100.0, 10.0)[2].unwrap().lat_m).abs() < 1e-12);
        assert!(t[1].is_none());
    }

    #[test]
    fn the_lead_changes_slot_when_the_radar_says() {
        let s = RadarScene {
            lead_slot: 4,
            lead_slot_changes: vec![SlotChange { at_s: 3.0, slot: 9 }],
            ..RadarScene::default()
        };
        assert_eq!((s.lead_slot_at(2.9), s.lead_slot_at(3.0)), (4, 9));
    }
}
