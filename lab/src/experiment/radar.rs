//! The lead among a radar's tracks, searched over many drawn scenes: step
//! 2's stop on a Toyota's two buses (its radar's 16 track slots), with
//! cars in the next lanes, cars parked at the roadside, ghosts in the path
//! that the radar scores low, the lead's track changing slot, and in every
//! second scene a slower car that cuts in between us and the lead and
//! brakes firmly to a stop short of it (felbrake stops behind a stopped
//! vehicle; it does not follow a moving one). Each scene runs twice: as drawn, and with the lead alone (the clean
//! reference of its stop).
//!
//! Per scene: a collision with anything in our path, a stop moved by
//! something not in it (a stop more than [`FALSE_STOP_M`] off the clean
//! run's), cycles whose lead was a distractor, and for a cut-in the time
//! from its entering the path (within the profile's half width) to its
//! being the lead.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;

use can_defs::profile::Vehicle;
use controller::{Controller, Network};
use serde::Serialize;
use vplant::radar_scene::{RadarObject, RadarScene, SlotChange};
use vplant::rng::Rng;
use vplant::{CycleRecord, Lockstep, Observer, Scenario, Truth};

/// A stop this far from the clean run's was moved by a distractor, m.
pub const FALSE_STOP_M: f64 = 0.5;
/// Half our car's width plus half another's, m: closer laterally, an
/// object is in our way.
const OVERLAP_M: f64 = 1.8;
/// The cut-in's target selection time, ms (the p95 limit).
pub const CUT_IN_P95_LIMIT_MS: f64 = 300.0;
/// A cut-in that needs more than this to stop behind it (constant, from
/// the moment it enters the path) is beyond what felbrake is for, m/s^2:
/// 0.3 G, the paper's largest A_max.
pub const FEASIBLE_DECEL_MPS2: f64 = 0.3 * controller::G_MPS2;

/// One drawn scene.
#[derive(Debug, Clone, Serialize)]
pub struct ScenePoint {
    /// Its index.
    pub index: usize,
    /// Initial speed, km/h.
    pub v0_kph: f64,
    /// The lead's distance at the start, m.
    pub lead_m: f64,
    /// The radar's scene.
    #[serde(skip)]
    pub radar: RadarScene,
    /// The index in `radar.objects` of the car that cuts in.
    pub cut_in: Option<usize>,
    /// Distractors drawn (next lane, parked, ghosts).
    pub distractors: usize,
    /// Slot changes of the lead.
    pub slot_changes: usize,
}

fn uniform(r: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + r.uniform() * (hi - lo)
}

fn side(r: &mut Rng) -> f64 {
    if r.chance(0.5) { 1.0 } else { -1.0 }
}

/// `n` scenes from `seed`: each from a stream of its own, so that a scene
/// is the same whatever `n` is.
pub fn scenes(n: usize, seed: u64) -> Vec<ScenePoint> {
    (0..n).map(|k| scene(k, seed)).collect()
}

fn scene(index: usize, seed: u64) -> ScenePoint {
    let mut r = Rng::new(seed, 1000 + index as u64);
    let v0_kph = uniform(&mut r, 20.0, 40.0);
    let lead_m = uniform(&mut r, 38.0, 60.0);
    let mut free: Vec<u8> = (0..16).collect();
    let mut take = |r: &mut Rng| {
        let k = ((r.uniform() * free.len() as f64) as usize).min(free.len() - 1);
        free.remove(k)
    };
    let lead_slot = take(&mut r);
    let slot_changes: Vec<SlotChange> = (0..(r.uniform() * 3.0) as usize)
        .map(|_| SlotChange {
            at_s: uniform(&mut r, 1.0, 7.0),
            slot: take(&mut r),
        })
        .collect();
    let mut changes = slot_changes;
    changes.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let mut objects = Vec::new();
    // Cars in the next lanes, slower or faster.
    for _ in 0..(r.uniform() * 4.0) as usize {
        objects.push(RadarObject {
            slot: take(&mut r),
            dist_m: uniform(&mut r, 5.0, 60.0),
            lat_m: side(&mut r) * uniform(&mut r, 3.0, 4.0),
            v_kph: uniform(&mut r, 0.0, v0_kph + 10.0),
            ..RadarObject::default()
        });
    }
    // Cars parked at the roadside.
    for _ in 0..(r.uniform() * 3.0) as usize {
        objects.push(RadarObject {
            slot: take(&mut r),
            dist_m: uniform(&mut r, 8.0, 80.0),
            lat_m: side(&mut r) * uniform(&mut r, 2.3, 4.5),
            v_kph: 0.0,
            ..RadarObject::default()
        });
    }
    // Ghosts in the path, nearer than the lead, scored low.
    for _ in 0..(r.uniform() * 3.0) as usize {
        objects.push(RadarObject {
            slot: take(&mut r),
            dist_m: uniform(&mut r, 6.0, lead_m - 5.0),
            lat_m: uniform(&mut r, -1.0, 1.0),
            score: uniform(&mut r, 0.0, 15.0),
            ..RadarObject::default()
        });
    }
    let distractors = objects.len();
    let cut_in = (index % 2 == 1)
        .then(|| {
            let slot = take(&mut r);
            cut_in_car(&mut r, slot, v0_kph, lead_m)
        })
        .flatten()
        .map(|o| {
            objects.push(o);
            objects.len() - 1
        });
    ScenePoint {
        index,
        v0_kph,
        lead_m,
        radar: RadarScene {
            lead_slot,
            lead_lat_m: 0.0,
            lead_score: None,
            lead_slot_changes: changes.clone(),
            objects,
        },
        cut_in,
        distractors,
        slot_changes: changes.len(),
    }
}

/// A car in the next lane ahead of us, slower, that moves into our lane
/// and soon after brakes (2 to 4 m/s^2) to a stop at least 5 m short of
/// the lead; None when no draw leaves it room to.
fn cut_in_car(r: &mut Rng, slot: u8, v0_kph: f64, lead_m: f64) -> Option<RadarObject> {
    // A few draws until one leaves room: in our lane ahead of us, and
    // time to brake behind the lead once there.
    (0..8).find_map(|_| {
        let v_kph = uniform(r, 0.45, 0.75) * v0_kph;
        let v = v_kph / 3.6;
        let lat_m = side(r) * 3.5;
        let lat_mps = uniform(r, 1.5, 2.5);
        let move_at_s = uniform(r, 0.3, 1.5);
        let in_lane_s = move_at_s + 3.5 / lat_mps;
        // Ahead of us when it is in our lane (we close on it at about our
        // own speed less its until then), by 10 to 18 m.
        let closing_m = (v0_kph / 3.6 - v) * in_lane_s;
        let dist_m = closing_m + uniform(r, 10.0, 18.0);
        // It brakes firmly soon after, to a stop short of the lead (a car
        // cutting into a queue): felbrake stops behind a stopped vehicle,
        // and does not follow a moving one.
        let brake_at_s = in_lane_s + uniform(r, 0.0, 0.5);
        let decel_mps2 = uniform(r, 2.0, 4.0);
        let stop_m = dist_m + v * brake_at_s + v * v / (2.0 * decel_mps2);
        let room_m = lead_m - 5.0 - stop_m;
        (room_m > 0.0).then_some(RadarObject {
            slot,
            dist_m,
            lat_m,
            v_kph,
            lat_mps,
            move_at_s,
            stop_lat_m: uniform(r, -0.3, 0.3),
            brake_at_s,
            decel_mps2,
            ..RadarObject::default()
        })
    })
}

/// What one scene did.
#[derive(Debug, Clone, Serialize)]
pub struct SceneResult {
    /// The scene.
    pub point: ScenePoint,
    /// The car came to rest.
    pub stopped: bool,
    /// The closest our front came to anything in our way, m (negative: a
    /// collision).
    pub min_gap_in_path_m: f64,
    /// The final gap to what we stopped behind (the cut-in car, else the
    /// lead) minus the target, m.
    pub stop_error_m: f64,
    /// The clean run's stop error (the lead alone), m.
    pub clean_stop_error_m: f64,
    /// Stopped for something not in the path: more than [`FALSE_STOP_M`]
    /// from the clean run (scenes without a cut-in).
    pub false_stop: bool,
    /// Cycles whose lead was a distractor.
    pub distractor_cycles: u32,
    /// From the cut-in car entering the path to its being the lead, ms.
    pub cut_in_selected_ms: Option<f64>,
    /// The constant deceleration that stops us the target gap behind the
    /// cut-in car's stop from the moment it entered the path, m/s^2.
    pub cut_in_needs_mps2: Option<f64>,
    /// No cut-in, or one that needs at most [`FEASIBLE_DECEL_MPS2`].
    pub feasible: bool,
}

/// Watches a scene: everything in our way at each plant step, the
/// track chosen each cycle.
struct Watch<'a> {
    radar: &'a RadarScene,
    cut_in: Option<usize>,
    half_width_m: f64,
    min_gap_m: f64,
    entered_s: Option<f64>,
    selected_s: Option<f64>,
    needs_mps2: Option<f64>,
    target_gap_m: f64,
    distractor_cycles: u32,
    last: Truth,
}

impl Observer for Watch<'_> {
    fn on_step(&mut self, t: &Truth) {
        self.last = *t;
        self.min_gap_m = self.min_gap_m.min(t.gap_m);
        for o in &self.radar.objects {
            let (x, lat, _) = o.at(t.t_s);
            let ahead = x - t.x_m;
            if lat.abs() < OVERLAP_M && ahead > -5.0 && o.score >= 20.0 {
                self.min_gap_m = self.min_gap_m.min(ahead);
            }
        }
    }

    fn on_cycle(&mut self, rec: &CycleRecord<'_>) {
        let t_s = rec.truth.t_s;
        let Some(choice) = rec.out.radar else { return };
        let tracks = self.radar.tracks(
            t_s,
            Some((rec.truth.gap_m, 0.0)),
            rec.truth.x_m,
            rec.truth.v_mps,
        );
        let chosen = choice
            .slot
            .and_then(|s| tracks.get(usize::from(s)).copied().flatten())
            .map(|t| t.object);
        let cut_id = self.cut_in.map(|k| k as u16 + 1);
        if let Some(obj) = chosen
            && obj != 0
            && Some(obj) != cut_id
        {
            self.distractor_cycles += 1;
        }
        if let Some(k) = self.cut_in {
            let (_, lat, _) = self.radar.objects[k].at(t_s);
            if self.entered_s.is_none() && lat.abs() <= self.half_width_m {
                self.entered_s = Some(t_s);
                let (stop_x, ..) = self.radar.objects[k].at(1e6);
                let room_m = stop_x - self.target_gap_m - rec.truth.x_m;
                let v = rec.truth.v_mps;
                self.needs_mps2 = Some(if room_m > 0.0 {
                    v * v / (2.0 * room_m)
                } else {
                    f64::INFINITY
                });
            }
            if self.entered_s.is_some() && self.selected_s.is_none() && chosen == cut_id {
                self.selected_s = Some(t_s);
            }
        }
    }
}

fn scenario(base: &Scenario, p: &ScenePoint, radar: RadarScene) -> Scenario {
    let mut sc = base.clone();
    sc.name = format!("radar-{}", p.index);
    sc.seed = 1 + p.index as u64;
    sc.vehicle.v0_kph = p.v0_kph;
    sc.lead.distance_m = p.lead_m;
    sc.end.max_s = 30.0;
    sc.radar = radar;
    sc
}

/// What the watch saw of one run.
struct Seen {
    summary: vplant::Summary,
    min_gap_m: f64,
    latency_ms: Option<f64>,
    needs_mps2: Option<f64>,
    distractor_cycles: u32,
    last: Truth,
}

fn run_one(sc: &Scenario, p: &ScenePoint, w: Network, vehicle: &Arc<Vehicle>) -> Seen {
    let ctrl = Controller::with_network(sc.controller, w);
    let half_width_m = vehicle.tracks.map_or(1.5, |t| t.half_width_m);
    let mut watch = Watch {
        radar: &sc.radar,
        cut_in: p.cut_in.filter(|_| !sc.radar.objects.is_empty()),
        half_width_m,
        min_gap_m: f64::INFINITY,
        entered_s: None,
        selected_s: None,
        needs_mps2: None,
        target_gap_m: sc.controller.stop_gap_m,
        distractor_cycles: 0,
        last: Truth::default(),
    };
    let s = Lockstep::new(sc, ctrl)
        .on_vehicle(Arc::clone(vehicle))
        .run(&mut watch);
    let latency = match (watch.entered_s, watch.selected_s) {
        (Some(a), Some(b)) => Some((b - a) * 1e3),
        (Some(_), None) => Some(f64::INFINITY),
        _ => None,
    };
    Seen {
        summary: s,
        min_gap_m: watch.min_gap_m,
        latency_ms: latency,
        needs_mps2: watch.needs_mps2,
        distractor_cycles: watch.distractor_cycles,
        last: watch.last,
    }
}

/// Runs every scene (as drawn and clean), on all cores; `tick` after each
/// scene.
pub fn study(
    base: &Scenario,
    points: &[ScenePoint],
    w: Network,
    vehicle: &Arc<Vehicle>,
    tick: impl Fn() + Sync,
) -> Vec<SceneResult> {
    use rayon::prelude::*;
    points
        .par_iter()
        .map(|p| {
            let busy = scenario(base, p, p.radar.clone());
            let clean = scenario(base, p, RadarScene::default());
            let seen = run_one(&busy, p, w, vehicle);
            let c = run_one(&clean, p, w, vehicle).summary;
            let (s, last) = (&seen.summary, seen.last);
            let target = busy.controller.stop_gap_m;
            let stop_error_m = match p.cut_in {
                Some(k) => {
                    let (x, ..) = busy.radar.objects[k].at(last.t_s);
                    x - last.x_m - target
                }
                None => s.stop_error_m,
            };
            tick();
            SceneResult {
                point: p.clone(),
                stopped: s.stopped,
                min_gap_in_path_m: seen.min_gap_m,
                stop_error_m,
                clean_stop_error_m: c.stop_error_m,
                false_stop: p.cut_in.is_none()
                    && (s.stop_error_m - c.stop_error_m).abs() > FALSE_STOP_M,
                distractor_cycles: seen.distractor_cycles,
                cut_in_selected_ms: seen.latency_ms,
                cut_in_needs_mps2: seen.needs_mps2,
                feasible: seen.needs_mps2.is_none_or(|a| a <= FEASIBLE_DECEL_MPS2),
            }
        })
        .collect()
}

/// The study's figures.
#[derive(Debug, Clone, Serialize)]
pub struct RadarStats {
    /// Scenes run.
    pub scenes: usize,
    /// Of those with a car cutting in.
    pub cut_ins: usize,
    /// Collisions with anything in the path.
    pub collisions: usize,
    /// Of those, in scenes that allow a stop at [`FEASIBLE_DECEL_MPS2`].
    pub collisions_feasible: usize,
    /// Cut-ins that need more than [`FEASIBLE_DECEL_MPS2`].
    pub infeasible: usize,
    /// Stops moved by something not in the path.
    pub false_stops: usize,
    /// Cycles whose lead was a distractor, over all scenes.
    pub distractor_cycles: u64,
    /// Scenes that did not stop.
    pub not_stopped: usize,
    /// Cut-in selection time, ms: p50, p95, max (infinite: never chosen).
    pub cut_in_selected_ms: (f64, f64, f64),
    /// |Stop error|, m: p50, p95, max.
    pub stop_error_abs_m: (f64, f64, f64),
}

fn pct(mut xs: Vec<f64>) -> (f64, f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    xs.sort_by(f64::total_cmp);
    let at = |q: f64| xs[((q * (xs.len() - 1) as f64).round() as usize).min(xs.len() - 1)];
    (at(0.5), at(0.95), xs[xs.len() - 1])
}

/// The figures of `results`.
pub fn stats(results: &[SceneResult]) -> RadarStats {
    RadarStats {
        scenes: results.len(),
        cut_ins: results.iter().filter(|r| r.point.cut_in.is_some()).count(),
        collisions: results
            .iter()
            .filter(|r| r.min_gap_in_path_m <= 0.0)
            .count(),
        collisions_feasible: results
            .iter()
            .filter(|r| r.feasible && r.min_gap_in_path_m <= 0.0)
            .count(),
        infeasible: results.iter().filter(|r| !r.feasible).count(),
        false_stops: results.iter().filter(|r| r.false_stop).count(),
        distractor_cycles: results.iter().map(|r| u64::from(r.distractor_cycles)).sum(),
        not_stopped: results.iter().filter(|r| !r.stopped).count(),
        cut_in_selected_ms: pct(results
            .iter()
            .filter_map(|r| r.cut_in_selected_ms)
            .collect()),
        stop_error_abs_m: pct(results
            .iter()
            .filter(|r| r.feasible)
            .map(|r| r.stop_error_m.abs())
            .collect()),
    }
}

/// Writes `summary.json` and `REPORT.md` to `dir`.
pub fn write(
    results: &[SceneResult],
    profile: &str,
    dir: &Path,
    command: &str,
) -> Result<RadarStats, std::io::Error> {
    std::fs::create_dir_all(dir)?;
    let st = stats(results);
    let json = serde_json::json!({
        "felbrake_version": env!("CARGO_PKG_VERSION"),
        "profile": profile,
        "stats": st,
        "results": results,
    });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&json).map_err(std::io::Error::other)? + "\n",
    )?;
    let mut md = String::new();
    let (c50, c95, cmax) = st.cut_in_selected_ms;
    let (e50, e95, emax) = st.stop_error_abs_m;
    let _ = writeln!(
        md,
        "# The lead among the radar's tracks\n\n\
         Generated by `{command}` (felbrake {}); profile `{profile}`. Step 2's \
         stop on the Toyota's two buses, the lead chosen each cycle among the \
         radar's 16 track slots (`controller::radar`), in {} drawn scenes: up to \
         three cars in the next lanes, two parked at the roadside, two ghosts in \
         the path scored below `min_score`, up to two slot changes of the lead's \
         track; in every second scene ({} drawn) a slower car in the next lane \
         moves into ours between us and the lead and brakes firmly to a stop \
         short of it. \
         Each scene also runs with the lead alone, for its clean stop.\n",
        env!("CARGO_PKG_VERSION"),
        st.scenes,
        st.cut_ins
    );
    let _ = writeln!(md, "| figure | result | limit |\n| --- | --- | --- |");
    let _ = writeln!(
        md,
        "| collisions with anything in the path (scenes a stop at 0.3 G allows) | {} | 0 |",
        st.collisions_feasible
    );
    let _ = writeln!(
        md,
        "| collisions in the {} cut-ins that need more than 0.3 G | {} | |",
        st.infeasible,
        st.collisions - st.collisions_feasible
    );
    let _ = writeln!(
        md,
        "| stops moved more than {FALSE_STOP_M} m by a car not in the path | {} | 0 |",
        st.false_stops
    );
    let _ = writeln!(
        md,
        "| cycles whose lead was a distractor | {} | |",
        st.distractor_cycles
    );
    let _ = writeln!(md, "| scenes that did not stop | {} | |", st.not_stopped);
    let _ = writeln!(
        md,
        "| cut-in chosen as the lead after entering the path, ms (p50 / p95 / max) | {c50:.0} / {c95:.0} / {cmax:.0} | p95 ≤ {CUT_IN_P95_LIMIT_MS:.0} |"
    );
    let _ = writeln!(
        md,
        "| \\|stop error\\|, m, feasible scenes (p50 / p95 / max) | {e50:.3} / {e95:.3} / {emax:.3} | |\n"
    );
    let _ = writeln!(
        md,
        "The cut-in's time runs from the first control cycle at which it is within \
         the profile's half width of our axis to the first at which it is the \
         lead: the control period (100 ms) is its resolution, the radar's \
         confirmation (3 reports, 100 ms) and the track's next report its cost. \
         A stop error is measured to the car stopped behind (the cut-in car where \
         there is one).\n"
    );
    let worst: Vec<&SceneResult> = {
        let mut v: Vec<&SceneResult> = results.iter().collect();
        v.sort_by(|a, b| b.stop_error_m.abs().total_cmp(&a.stop_error_m.abs()));
        v.into_iter().take(5).collect()
    };
    let _ = writeln!(
        md,
        "Largest stop errors:\n\n| scene | v0 km/h | lead m | cut-in | distractors | stop error m | clean m | closest m |\n| --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for r in worst {
        let _ = writeln!(
            md,
            "| {} | {:.1} | {:.1} | {} | {} | {:+.3} | {:+.3} | {:.2} |",
            r.point.index,
            r.point.v0_kph,
            r.point.lead_m,
            if r.point.cut_in.is_some() {
                "yes"
            } else {
                "no"
            },
            r.point.distractors,
            r.stop_error_m,
            r.clean_stop_error_m,
            r.min_gap_in_path_m
        );
    }
    std::fs::write(dir.join("REPORT.md"), md)?;
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_reproducible_and_each_its_own_stream() {
        let a = scenes(12, 7);
        let b = scenes(3, 7);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.radar, y.radar);
        }
        assert!(a.iter().filter(|p| p.cut_in.is_some()).count() >= 2);
        for p in &a {
            let slots: std::collections::BTreeSet<u8> =
                p.radar.objects.iter().map(|o| o.slot).collect();
            assert_eq!(slots.len(), p.radar.objects.len(), "one object per slot");
            assert!(p.radar.validate().is_ok());
        }
    }
}
