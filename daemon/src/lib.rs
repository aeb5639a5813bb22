//! felbrake, the daemon: the real-time control loop on SocketCAN (or the
//! in-process bus of the lockstep simulation), every cycle logged to MCAP,
//! the learned weights kept on disk, run as a systemd service.
//!
//! - [`config`]: the TOML configuration, validated with errors naming the key;
//! - [`rt`]: mlockall, SCHED_FIFO, CPU pinning, a pre-faulted stack;
//! - [`clock`]: CLOCK_MONOTONIC with absolute `clock_nanosleep`, or simulated time;
//! - [`bus`]: the SocketCAN raw socket and the in-process bus;
//! - [`candump`]: candump -l logs, to and from MCAP;
//! - [`control`]: the loop itself;
//! - [`record`], [`queue`] and [`logger`]: what is logged, how it reaches
//!   the logger thread, and the MCAP writer;
//! - [`logread`]: reading the logs back, tolerant of a file cut short;
//! - [`weights`]: atomic save and tolerant load of the weights;
//! - [`replay`]: replaying logs through the same path, exactly or what-if;
//! - [`vehicle`]: the car's vehicle profile, checked against the configuration;
//! - [`run`]: all of it together, as `felbrake run` does it.
#![deny(missing_docs)]
// deny, not forbid: one audited FFI call (rt::release_free_heap) allows it.
#![deny(unsafe_code)]

pub mod bus;
pub mod candump;
pub mod clock;
pub mod config;
pub mod control;
pub mod logger;
pub mod logread;
pub mod queue;
pub mod record;
pub mod replay;
pub mod rt;
pub mod run;
pub mod stats;
pub mod vehicle;
pub mod weights;
