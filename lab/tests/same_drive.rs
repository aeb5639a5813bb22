//! The lockstep simulation (`felbrake-lab sim`) and the daemon's own loop
//! on the in-process bus (`felbrake-lab run --sim`, and `sim --log-dir`)
//! step the same car on the same wire (vplant's `VehicleEcu` and `Wire`)
//! at the same phase: they drive the same stop, byte for byte, every frame
//! received and every cycle record.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use can_defs::Frame;
use controller::{Controller, CycleOutput};
use felbrake::config::Config;
use felbrake::logread::LogFile;
use felbrake::record::{CycleJson, CycleLog, CycleTiming, FrameJson, topic};
use felbrake::run::{BusChoice, RunOptions, run};
use vplant::{CycleRecord, Lockstep, Observer, Scenario, SimBus};

/// What the lockstep run's controller saw and did, cycle by cycle.
#[derive(Default)]
struct Cycles(Vec<(Vec<Frame>, CycleOutput)>);

impl Observer for Cycles {
    fn on_cycle(&mut self, rec: &CycleRecord<'_>) {
        self.0.push((rec.rx.to_vec(), *rec.out));
    }
}

#[test]
fn the_lockstep_simulation_and_the_daemons_loop_drive_the_same_stop_byte_for_byte() {
    let sc = Scenario::builtin("step2").unwrap();
    let start = felbrake::weights::shipped(sc.controller.network.seed);
    let mut lockstep = Lockstep::new(&sc, Controller::with_network(sc.controller, start));
    let mut seen = Cycles::default();
    let summary = lockstep.run(&mut seen);
    let n = seen.0.len();
    assert!(summary.stopped && n > 50, "{summary:?}");

    // The same drive through the daemon's loop, logger and in-process bus.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config {
        controller: sc.controller,
        can_rx: sc.node,
        ..Default::default()
    };
    cfg.control_loop.allow_non_realtime = true;
    cfg.control_loop.lock_memory = false;
    cfg.log.dir = dir.path().join("log");
    cfg.paths.weights = dir.path().join("w.json");
    std::fs::write(&cfg.paths.weights, start.to_json()).unwrap();
    let bus = BusChoice::in_process(SimBus::new(&sc, cfg.period_ns()), false);
    let opts = RunOptions {
        max_cycles: Some(n as u64),
        log_prefix: Some("same".into()),
        identify: false,
    };
    let r = run(&cfg, "", bus, &opts, Arc::new(AtomicBool::new(false))).unwrap();
    let log = LogFile::read_path(&r.log.unwrap().files[0]).unwrap();

    // Every frame the loop read, in its cycle, as the lockstep node read it.
    let mut rx: Vec<Vec<Frame>> = vec![Vec::new()];
    for m in &log.messages {
        match log.channels.get(&m.channel_id).map(|c| c.topic.as_str()) {
            Some(topic::CAN_RX) => rx
                .last_mut()
                .unwrap()
                .push(FrameJson::parse_mono(&m.data).unwrap()),
            Some(topic::CYCLE) => rx.push(Vec::new()),
            _ => {}
        }
    }
    let logged: Vec<&[u8]> = log.topic(topic::CYCLE).map(|m| m.data.as_slice()).collect();
    assert_eq!(logged.len(), n);
    for (k, ((frames, out), raw)) in seen.0.iter().zip(&logged).enumerate() {
        assert_eq!(&rx[k], frames, "cycle {k}: the frames read");
        // The lockstep cycle's outputs with the loop's own timing fields:
        // the record must be the logged one, byte for byte.
        let j: CycleJson = serde_json::from_slice(raw).unwrap();
        let ours = CycleJson::from_log(&CycleLog {
            timing: CycleTiming::of(&j),
            out: *out,
            learning_enabled: j.learning_enabled,
            rx_frames: j.rx_frames,
        });
        assert_eq!(
            String::from_utf8(serde_json::to_vec(&ours).unwrap()).unwrap(),
            String::from_utf8(raw.to_vec()).unwrap(),
            "cycle {k}"
        );
    }
}

#[test]
fn the_daemons_loop_keeps_the_cars_clock_on_simulated_time() {
    // Loop time and car time agree: the first cycle at one period, as in
    // the lockstep run, and every frame stamped with the car's time.
    let sc = Scenario::builtin("step2").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.control_loop.allow_non_realtime = true;
    cfg.control_loop.lock_memory = false;
    cfg.log.dir = dir.path().join("log");
    cfg.paths.weights = dir.path().join("w.json");
    let bus = BusChoice::in_process(SimBus::new(&sc, cfg.period_ns()), false);
    let opts = RunOptions {
        max_cycles: Some(3),
        log_prefix: Some("clock".into()),
        identify: false,
    };
    let r = run(&cfg, "", bus, &opts, Arc::new(AtomicBool::new(false))).unwrap();
    let log = LogFile::read_path(&r.log.unwrap().files[0]).unwrap();
    let t: Vec<u64> = log
        .parsed::<CycleJson>(topic::CYCLE)
        .unwrap()
        .iter()
        .map(|c| c.t_mono_ns)
        .collect();
    assert_eq!(t, [100_000_000, 200_000_000, 300_000_000]);
}
