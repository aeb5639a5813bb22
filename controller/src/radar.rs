//! The lead among a radar's tracks: the nearest object in the car's path
//! that the radar has tracked long enough to believe.
//!
//! A radar such as Toyota's TSS-P reports up to 16 tracks, each in a slot
//! of its own, 20 times a second. About half of the slots hold a track,
//! and most of those are not the lead: cars in the next lanes, the
//! roadside, ghosts. One car ahead often shows as several tracks at almost
//! the same distance, and the nearest of them changes slot a few times a
//! second by some 15 cm, while a real change of lead (a car cutting in)
//! steps metres. So identity is kinematic, not the slot's:
//!
//! - a slot's **streak** counts its consecutive reports of one object:
//!   each new report must continue the last (its distance where the last
//!   one's relative speed puts it, its relative speed and lateral offset
//!   changed at a physical rate); a report flagged `NEW_TRACK`, one that
//!   jumps, or one after the slot was empty or stale starts a new object
//!   at 1;
//! - a track is **eligible** when it is fresh, valid, within the path's
//!   half width of the car's axis, scored at least `min_score` (where the
//!   radar scores), and either confirmed (a streak of `confirm_frames`) or
//!   continuing the lead chosen before (another slot's report of the same
//!   car needs no confirmation);
//! - the lead is the **nearest eligible** track: the same object as before
//!   if it continues the last lead, a new one (a cut-in) if not;
//! - the lead is followed between cycles by every report in the path that
//!   continues it;
//! - with no eligible track, a lead seen within `hold` is **held**: the
//!   controller gets no reading this cycle and carries the gap on by
//!   odometry, as for a radar dropout; lost for longer it is **gone**.
//!
//! Each cycle's choice and why ([`Choice`]) is logged with the cycle.

use can_defs::profile::{MAX_TRACKS, TrackSelection};

use crate::supervisor::LeadInput;

/// A report may miss the distance its previous one predicts (d + v_rel
/// dt) by this much, m: radar noise (a few cm in vplant, a few dm on a
/// real radar), the several reflections of one car and the 0.01 m
/// quantum, with margin.
const DIST_TOL_M: f64 = 1.0;
/// Its relative speed may change by this much, m/s, plus
/// `REL_ACCEL_MPS2` per second since.
const REL_SPEED_TOL_MPS: f64 = 1.0;
/// Both cars braking or accelerating as hard as tyres allow, in opposite
/// senses, m/s^2.
const REL_ACCEL_MPS2: f64 = 2.0 * crate::G_MPS2;
/// Its lateral offset may change by this much, m, plus `LATERAL_MPS` per
/// second since: the radar's lateral noise is tenths of a metre.
const LATERAL_TOL_M: f64 = 1.0;
/// The fastest a car moves sideways, m/s (a brisk lane change is 1 to 2).
const LATERAL_MPS: f64 = 4.0;

/// One report of a slot (its first message), as decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackReport {
    /// Longitudinal distance, m.
    pub dist_m: f64,
    /// Lateral offset from the car's axis, m.
    pub lat_m: f64,
    /// Its speed minus ours, m/s.
    pub v_rel_mps: f64,
    /// The slot holds a track.
    pub valid: bool,
    /// The radar says this is a new track.
    pub new_track: bool,
}

/// A report and when it came.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Seen {
    r: TrackReport,
    t_ns: u64,
    /// The mean wheel speed current when it came, m/s.
    wheel_mps: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Slot {
    last: Option<Seen>,
    score: Option<f64>,
    streak: u32,
}

/// Why the cycle's lead is what it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// No fresh, valid track at all.
    #[default]
    NoTrack,
    /// Tracks, but none in the path.
    NoneInPath,
    /// Tracks in the path, none confirmed (nor continuing the lead), or
    /// scored below `min_score`.
    NoneConfirmed,
    /// The nearest eligible track, continuing the lead.
    SameLead,
    /// The nearest eligible track, a new object (first lead, or a cut-in).
    NewLead,
    /// No eligible track: the lead seen within `hold`, held.
    Held,
}

/// The cycle's choice, for the log.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Choice {
    /// The slot chosen (None: no reading this cycle).
    pub slot: Option<u8>,
    /// Why.
    pub reason: Reason,
    /// Fresh valid tracks.
    pub valid: u8,
    /// Of those, in the path.
    pub in_path: u8,
    /// Of those, eligible.
    pub eligible: u8,
    /// The chosen track's distance, lateral offset and score (NaN: none).
    pub dist_m: f64,
    /// Lateral offset, m.
    pub lat_m: f64,
    /// Score (NaN where the radar scores none).
    pub score: f64,
}

/// The lead as chosen last: where it was and when.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Lead {
    seen: Seen,
}

/// The tracks and the lead chosen among them.
#[derive(Debug, Clone)]
pub struct Tracks {
    sel: TrackSelection,
    timeout_ns: u64,
    hold_ns: u64,
    slots: [Slot; MAX_TRACKS],
    lead: Option<Lead>,
}

/// Whether `r` at `t_ns` continues `prev`.
fn continues(prev: &Seen, r: &TrackReport, t_ns: u64) -> bool {
    let dt = t_ns.saturating_sub(prev.t_ns) as f64 * 1e-9;
    follows_along(
        (prev.r.dist_m, prev.r.v_rel_mps),
        (r.dist_m, r.v_rel_mps),
        dt,
    ) && (r.lat_m - prev.r.lat_m).abs() <= LATERAL_TOL_M + LATERAL_MPS * dt
}

/// Whether a report (distance m, relative speed m/s) can follow `prev`,
/// `dt_s` later, along the road: the distance moved at the mean relative
/// speed, and that speed changed at a physical rate. A track and a lead
/// object ([`crate::node`]) are held to the same.
pub(crate) fn follows_along(prev: (f64, f64), now: (f64, f64), dt_s: f64) -> bool {
    let v_mean = 0.5 * (now.1 + prev.1);
    let predicted_m = prev.0 + v_mean * dt_s;
    (now.0 - predicted_m).abs() <= DIST_TOL_M + 0.5 * REL_ACCEL_MPS2 * dt_s * dt_s
        && (now.1 - prev.1).abs() <= REL_SPEED_TOL_MPS + REL_ACCEL_MPS2 * dt_s
}

impl Tracks {
    /// No track yet. A slot not reported for `timeout_ns` is empty; a
    /// lead not seen for `hold_ns` is gone.
    pub fn new(sel: TrackSelection, timeout_ns: u64, hold_ns: u64) -> Self {
        Self {
            sel,
            timeout_ns,
            hold_ns,
            slots: [Slot::default(); MAX_TRACKS],
            lead: None,
        }
    }

    /// A slot's position report at `t_ns`; `wheel_mps` the mean wheel speed
    /// then.
    pub fn on_report(&mut self, slot: u8, r: TrackReport, t_ns: u64, wheel_mps: Option<f64>) {
        let timeout = self.timeout_ns;
        let Some(s) = self.slots.get_mut(usize::from(slot)) else {
            return;
        };
        let before = s
            .last
            .filter(|p| p.r.valid && t_ns.saturating_sub(p.t_ns) <= timeout);
        s.streak = match before {
            _ if !r.valid => 0,
            Some(p) if !r.new_track && continues(&p, &r, t_ns) => s.streak.saturating_add(1),
            _ => 1,
        };
        let seen = Seen { r, t_ns, wheel_mps };
        s.last = Some(seen);
        // The lead is followed between cycles by any report that continues
        // it in the path, so that its hold counts from its last report,
        // not from the cycle that chose it.
        let in_path = r.valid && r.lat_m.abs() <= self.sel.half_width_m;
        if let Some(l) = self.lead.as_mut()
            && in_path
            && !r.new_track
            && t_ns >= l.seen.t_ns
            && continues(&l.seen, &r, t_ns)
        {
            l.seen = seen;
        }
    }

    /// A slot's score.
    pub fn on_score(&mut self, slot: u8, score: f64) {
        if let Some(s) = self.slots.get_mut(usize::from(slot)) {
            s.score = Some(score);
        }
    }

    /// Forgets every track and the lead (the radar's bus restarted).
    pub fn reset(&mut self) {
        self.slots = [Slot::default(); MAX_TRACKS];
        self.lead = None;
    }

    /// Any slot reported within the timeout: the radar is alive.
    pub fn fresh(&self, now_ns: u64) -> bool {
        self.newest_ns()
            .is_some_and(|t| now_ns.saturating_sub(t) <= self.timeout_ns)
    }

    /// When the newest report of any slot came.
    pub fn newest_ns(&self) -> Option<u64> {
        self.slots
            .iter()
            .filter_map(|s| s.last.map(|l| l.t_ns))
            .max()
    }

    /// The lead at `now_ns`: the reading for the controller (valid false:
    /// none this cycle) and the choice, for the log.
    pub fn choose(&mut self, now_ns: u64) -> (LeadInput, Choice) {
        let hw = self.sel.half_width_m;
        let mut c = Choice {
            dist_m: f64::NAN,
            lat_m: f64::NAN,
            score: f64::NAN,
            ..Choice::default()
        };
        let lead = self
            .lead
            .filter(|l| now_ns.saturating_sub(l.seen.t_ns) <= self.hold_ns);
        let mut best: Option<(usize, Seen, bool)> = None;
        let n = usize::from(self.sel.count).min(MAX_TRACKS);
        for (k, s) in self.slots[..n].iter().enumerate() {
            let Some(seen) = s
                .last
                .filter(|l| l.r.valid && now_ns.saturating_sub(l.t_ns) <= self.timeout_ns)
            else {
                continue;
            };
            c.valid += 1;
            if seen.r.lat_m.abs() > hw {
                continue;
            }
            c.in_path += 1;
            let scored_low = self.sel.scored && s.score.is_none_or(|v| v < self.sel.min_score);
            let same = lead.is_some_and(|l| continues(&l.seen, &seen.r, seen.t_ns));
            let confirmed = s.streak >= u32::from(self.sel.confirm_frames);
            if scored_low || !(confirmed || same) {
                continue;
            }
            c.eligible += 1;
            if best.is_none_or(|(_, b, _)| seen.r.dist_m < b.r.dist_m) {
                best = Some((k, seen, same));
            }
        }
        let reading = match best {
            Some((k, seen, same)) => {
                self.lead = Some(Lead { seen });
                c.slot = u8::try_from(k).ok();
                c.reason = if same {
                    Reason::SameLead
                } else {
                    Reason::NewLead
                };
                c.dist_m = seen.r.dist_m;
                c.lat_m = seen.r.lat_m;
                c.score = self.slots[k].score.unwrap_or(f64::NAN);
                LeadInput {
                    valid: true,
                    dist_m: seen.r.dist_m,
                    v_rel_mps: seen.r.v_rel_mps,
                    wheel_mps: seen.wheel_mps,
                    age_s: now_ns.saturating_sub(seen.t_ns) as f64 * 1e-9,
                }
            }
            None => {
                c.reason = match (lead, c.valid, c.in_path) {
                    (Some(_), _, _) => Reason::Held,
                    (None, 0, _) => Reason::NoTrack,
                    (None, _, 0) => Reason::NoneInPath,
                    (None, _, _) => Reason::NoneConfirmed,
                };
                self.lead = lead;
                LeadInput::default()
            }
        };
        (reading, c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn sel() -> TrackSelection {
        TrackSelection {
            count: 16,
            half_width_m: 1.5,
            confirm_frames: 3,
            min_score: 20.0,
            scored: true,
        }
    }

    fn tracks() -> Tracks {
        Tracks::new(sel(), 250 * MS, 125 * MS)
    }

    fn report(dist_m: f64, lat_m: f64, v_rel_mps: f64) -> TrackReport {
        TrackReport {
            dist_m,
            lat_m,
            v_rel_mps,
            valid: true,
            new_track: false,
        }
    }

    /// `reports` (slot, distance, lateral, relative speed) every 50 ms from
    /// `t0_ms` for `frames` frames, each object moving at its relative
    /// speed; every slot scored 80.
    fn feed(t: &mut Tracks, t0_ms: u64, frames: u64, reports: &[(u8, f64, f64, f64)]) -> u64 {
        for f in 0..frames {
            let t_ms = t0_ms + 50 * f;
            for &(slot, d, y, v) in reports {
                let r = report(d + v * (t_ms - t0_ms) as f64 * 1e-3, y, v);
                t.on_report(slot, r, t_ms * MS, Some(10.0));
                t.on_score(slot, 80.0);
            }
        }
        t0_ms + 50 * frames
    }

    #[test]
    fn the_nearest_confirmed_track_in_the_path_is_the_lead_and_the_next_lane_never() {
        let mut t = tracks();
        // A car in the next lane, nearer; the lead further on in ours.
        let end = feed(&mut t, 0, 4, &[(3, 20.0, 3.5, -2.0), (7, 35.0, 0.2, -5.0)]);
        let (r, c) = t.choose(end * MS);
        // The newest report, 150 ms in.
        assert!(r.valid && (r.dist_m - 34.25).abs() < 1e-9, "{r:?}");
        assert_eq!(
            (c.slot, c.reason, c.valid, c.in_path),
            (Some(7), Reason::NewLead, 2, 1)
        );
        let end = feed(
            &mut t,
            end,
            2,
            &[(3, 19.6, 3.5, -2.0), (7, 34.0, 0.2, -5.0)],
        );
        assert_eq!(t.choose(end * MS).1.reason, Reason::SameLead);
    }

    #[test]
    fn a_track_is_believed_after_its_streak_and_a_low_score_never() {
        let mut t = tracks();
        let end = feed(&mut t, 0, 2, &[(1, 30.0, 0.0, 0.0)]);
        let (r, c) = t.choose(end * MS);
        assert!(!r.valid);
        assert_eq!(c.reason, Reason::NoneConfirmed);
        let end = feed(&mut t, end, 1, &[(1, 30.0, 0.0, 0.0)]);
        assert!(t.choose(end * MS).0.valid, "third report: confirmed");
        // A ghost: confirmed, but scored 5.
        let mut g = tracks();
        let end = feed(&mut g, 0, 6, &[(2, 15.0, 0.3, 0.0)]);
        g.on_score(2, 5.0);
        assert_eq!(g.choose(end * MS).1.reason, Reason::NoneConfirmed);
    }

    #[test]
    fn the_same_car_in_another_slot_continues_the_lead_a_jump_is_a_new_object() {
        let mut t = tracks();
        let end = feed(&mut t, 0, 4, &[(4, 25.0, 0.0, -3.0)]);
        assert_eq!(t.choose(end * MS).1.slot, Some(4));
        // Slot 4 loses it; slot 9 has it, 15 cm further, a new track there.
        t.on_report(
            4,
            TrackReport {
                valid: false,
                ..report(0.0, 0.0, 0.0)
            },
            end * MS,
            None,
        );
        let mut r = report(25.0 - 3.0 * 0.2 + 0.15, 0.1, -3.0);
        r.new_track = true;
        t.on_report(9, r, end * MS, Some(10.0));
        t.on_score(9, 60.0);
        let (lead, c) = t.choose(end * MS + MS);
        assert!(lead.valid, "no confirmation needed for the same car");
        assert_eq!((c.slot, c.reason), (Some(9), Reason::SameLead));
        // A car cuts in 12 m ahead, tracked for long in the next lane,
        // moving across at 1.5 m/s: the lead from the frame it is in the path.
        let mut cut = tracks();
        let mut end = feed(
            &mut cut,
            0,
            6,
            &[(4, 40.0, 0.0, -3.0), (11, 12.0, 3.0, -1.0)],
        );
        let mut lat_m = 3.0;
        let mut d4_m = 40.0 - 3.0 * 0.3;
        let mut d11_m = 12.0 - 0.3;
        loop {
            let (lead, c) = cut.choose(end * MS);
            if lat_m <= 1.5 {
                assert_eq!(
                    (c.slot, c.reason),
                    (Some(11), Reason::NewLead),
                    "the cut-in, at once"
                );
                assert!((lead.dist_m - d11_m).abs() < 1e-9);
                break;
            }
            assert_eq!(c.slot, Some(4), "the lead while the other is in its lane");
            lat_m -= 0.075;
            d4_m -= 0.15;
            d11_m -= 0.05;
            end = feed(
                &mut cut,
                end,
                1,
                &[(4, d4_m, 0.0, -3.0), (11, d11_m, lat_m, -1.0)],
            );
        }
    }

    #[test]
    fn a_lead_lost_for_a_frame_is_held_for_longer_gone() {
        let mut t = tracks();
        let end = feed(&mut t, 0, 4, &[(4, 25.0, 0.0, 0.0)]);
        assert!(t.choose(end * MS).0.valid);
        // The slot reports nothing valid from here on.
        for f in 0..4u64 {
            let at = (end + 50 * f) * MS;
            t.on_report(
                4,
                TrackReport {
                    valid: false,
                    ..report(0.0, 0.0, 0.0)
                },
                at,
                None,
            );
        }
        // Last seen 50 ms before `end`: 100 ms later it is held...
        let (r, c) = t.choose((end + 50) * MS);
        assert!(!r.valid);
        assert_eq!(c.reason, Reason::Held);
        // ...200 ms later, gone.
        let (_, c) = t.choose((end + 150) * MS);
        assert_eq!(c.reason, Reason::NoTrack);
        // Back again: now a new object, confirmed afresh.
        let back = feed(&mut t, end + 250, 1, &[(4, 25.0, 0.0, 0.0)]);
        assert_eq!(t.choose(back * MS).1.reason, Reason::NoneConfirmed);
    }
}
