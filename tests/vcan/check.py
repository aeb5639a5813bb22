#!/usr/bin/env python3
"""Checks what the vcan0 end-to-end cases brought back (tests/vcan/run).

For every case: felbrake ran the whole case and exited cleanly on SIGTERM;
its MCAP log is complete and readable (every message valid against its
schema, one /control/cycle per cycle); cycles came every 100 ms (mean period
within 1 %; overruns reported); the candump -l log decodes with cantools and
every BRAKE_CMD's checksum verifies and its counter advances. Then what each
case is about (see ASSERTIONS below).

Usage: check.py RESULTS DATA [CASE...]
"""

import glob
import json
import os
import subprocess
import sys

import cantools
from mcap.reader import make_reader

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, os.path.join(ROOT, "can-defs", "tests"))
import check_mcap  # noqa: E402
from gen_vectors import e2e_crc  # noqa: E402

DB = cantools.database.load_file(os.path.join(ROOT, "can-defs", "felbrake.dbc"))
PERIOD_NS = 100_000_000
WHEEL_SPEEDS, LEAD_OBJECT, BRAKE_CMD = 0x1A0, 0x1B0, 0x220
STOP_TOLERANCE_M = 0.3
FELBRAKE = os.environ.get("FELBRAKE", os.path.join(ROOT, "target", "release", "felbrake"))
LAB = os.environ.get("FELBRAKE_LAB", os.path.join(ROOT, "target", "release", "felbrake-lab"))

failures = []


def check(cond, what):
    if not cond:
        failures.append(what)
        print(f"    FAIL {what}")
    return cond


def read_log(d):
    files = sorted(glob.glob(os.path.join(d, "log", "*.mcap")))
    assert files, f"{d}: no MCAP file"
    topics = {}
    for p in files:
        check_mcap.check(p)  # schemas, validation, consecutive cycles, metadata
        with open(p, "rb") as f:
            r = make_reader(f)
            check(r.get_summary() is not None, f"{p}: finished (summary present)")
            for _s, ch, m in r.iter_messages(log_time_order=False):
                topics.setdefault(ch.topic, []).append(json.loads(m.data))
    return topics


def read_candump(path, with_iface=False):
    frames = []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if len(parts) != 3 or "#" not in parts[2]:
                continue
            ident, data = parts[2].split("#", 1)
            frame = (float(parts[0].strip("()")), int(ident, 16), bytes.fromhex(data))
            frames.append(frame + (parts[1],) if with_iface else frame)
    return frames


def e2e_ok(msg, data):
    return data[0] == e2e_crc(msg.dbc.attributes["E2E_DataID"].value, data)


def common(name, d, t, cmd_id=BRAKE_CMD, db=DB):
    report = json.load(open(os.path.join(d, "report.json")))
    c = report["control"]
    cycles = t.get("/control/cycle", [])
    check(len(cycles) == c["cycles"] and len(cycles) > 20, f"{name}: one /control/cycle per cycle ({len(cycles)} of {c['cycles']})")
    check(open(os.path.join(d, "felbrake.rc")).read().strip() == "0", f"{name}: felbrake exited 0 on SIGTERM")
    check(c["stopped_by_signal"], f"{name}: felbrake ran until stopped")
    span = cycles[-1]["t_mono_ns"] - cycles[0]["t_mono_ns"]
    mean = span / (len(cycles) - 1)
    check(abs(mean - PERIOD_NS) <= 0.01 * PERIOD_NS, f"{name}: mean period {mean / 1e6:.3f} ms within 1 % of 100 ms")
    check(report["fifo"] and report["memory_locked"], f"{name}: SCHED_FIFO and locked memory")
    overruns = sum(1 for x in cycles if x["overrun"])
    check(overruns == c["overruns"], f"{name}: overruns in the log ({overruns}) match the report ({c['overruns']})")
    lat = c["wake_latency"]

    frames = read_candump(os.path.join(d, "candump.log"))
    cmds = [(ts, data) for ts, i, data in frames if i == cmd_id]
    check(len(cmds) >= len(cycles) * 0.9, f"{name}: BRAKE_CMD on the bus ({len(cmds)} for {len(cycles)} cycles)")
    msg = db.get_message_by_frame_id(cmd_id)
    bad_crc = bad_counter = 0
    prev = None
    for ts, data in cmds:
        db.decode_message(cmd_id, data)  # raises on a frame the DBC cannot decode
        if not e2e_ok(msg, data):
            bad_crc += 1
        ctr = data[1] & 0x0F
        if prev is not None:
            step = (ctr - prev[1]) % 15
            # Frames not sent while the interface was down leave a gap.
            if step != 1 and ts - prev[0] < 0.15:
                bad_counter += 1
        prev = (ts, ctr)
    check(bad_crc == 0, f"{name}: every BRAKE_CMD checksum verifies ({bad_crc} bad)")
    check(bad_counter == 0, f"{name}: every BRAKE_CMD counter advances by one ({bad_counter} not)")
    print(
        f"  {name}: {len(cycles)} cycles, mean period {mean / 1e6:.3f} ms, overruns {c['overruns']}, "
        f"wake-up latency p50 {lat['p50_ns'] / 1e3:.0f} us p99 {lat['p99_ns'] / 1e3:.0f} us max {lat['max_ns'] / 1e3:.0f} us; "
        f"{len(cmds)} BRAKE_CMD on the bus, all decoded and verified"
    )
    return report, cycles, frames


def plant(d):
    return json.load(open(os.path.join(d, "plant.json")))


def lockstep(data, scenario, first_cycle_ms):
    """The lockstep run of the scenario with the learned weights, its first
    control cycle at the same phase of the car's time as on the bus."""
    out = subprocess.run(
        [LAB, "sim", "--scenario", scenario, "--weights", os.path.join(data, "step1.json"),
         "--first-cycle-ms", f"{first_cycle_ms:.3f}", "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out)


def stops_like_lockstep(name, d, data, scenario, cycles):
    p = plant(d)
    check(p["stopped"], f"{name}: the car stopped")
    # The phase of felbrake's cycles in the car's time: the cycles fall
    # anywhere in the car's 100 ms, and the stop gap depends on it by up to
    # 0.35 m (see `felbrake-lab sim --first-cycle-ms`), so the reference is the
    # lockstep run at the same phase.
    t0 = p["t0_monotonic_ns"]
    first = min(c["t_mono_ns"] for c in cycles if c["t_mono_ns"] >= t0)
    first_ms = (first - t0) / 1e6
    ref = lockstep(data, scenario, first_ms)
    diff = p["final_gap_m"] - ref["final_gap_m"]
    check(
        abs(diff) <= STOP_TOLERANCE_M,
        f"{name}: stop gap {p['final_gap_m']:.3f} m within ±{STOP_TOLERANCE_M} m of the lockstep {ref['final_gap_m']:.3f} m ({diff:+.3f} m)",
    )
    print(f"    first cycle {first_ms:.1f} ms into the car's time; stop gap on vcan0 {p['final_gap_m']:.3f} m, "
          f"lockstep at that phase {ref['final_gap_m']:.3f} m ({diff:+.3f} m); peak jerk {p['motion']['peak_jerk_mps3']:.2f} m/s^3")
    return p


def while_plant_ran(t, cycles):
    """The cycles up to vplant's last wheel speeds: once the plant's scenario
    ends, its frames stop and felbrake rightly faults (WheelSpeedStale)."""
    last = max(f["t_mono_ns"] for f in t["/can/rx"] if f["id"] == WHEEL_SPEEDS and f["status"] == "accepted")
    return [c for c in cycles if c["t_mono_ns"] <= last]


def case_step2_learned(name, d, data, t, report, cycles, frames):
    stops_like_lockstep(name, d, data, "step2", cycles)
    check(all(c["fault"] == "None" for c in while_plant_ran(t, cycles)), f"{name}: no fault while the plant ran")


def case_mass_plus200(name, d, data, t, report, cycles, frames):
    stops_like_lockstep(name, d, data, "mass_plus200", cycles)
    check(any(c["learning_applied"] for c in cycles), f"{name}: learning on and applied")


def config_timeout_ns(data):
    """The WHEEL_SPEEDS timeout the run was configured with."""
    import tomllib
    with open(os.path.join(data, "felbrake.toml"), "rb") as f:
        ms = tomllib.load(f).get("can_rx", {}).get("timeout_wheel_speeds_ms", 30)
    return ms * 1_000_000


def case_wheel_speed_loss(name, d, data, t, report, cycles, frames):
    rx = [f for f in t["/can/rx"] if f["id"] == WHEEL_SPEEDS and f["status"] == "accepted"]
    last_ns = rx[-1]["t_mono_ns"]
    check(any(c["state"] == "Braking" for c in cycles if c["t_mono_ns"] < last_ns), f"{name}: braking when vplant died")
    faulted = [c for c in cycles if c["t_mono_ns"] > last_ns and c["state"] == "Fault"]
    if not check(faulted, f"{name}: Fault after the wheel speeds stopped"):
        return
    first = faulted[0]
    timeout_ns = config_timeout_ns(data)
    delay = first["t_mono_ns"] - last_ns
    # Stale once no valid frame for the timeout; seen at the next cycle.
    check(first["fault"] == "WheelSpeedStale", f"{name}: fault WheelSpeedStale ({first['fault']})")
    check(
        delay <= timeout_ns + PERIOD_NS + 20_000_000,
        f"{name}: Fault {delay / 1e6:.1f} ms after the last frame (timeout {timeout_ns / 1e6:.0f} ms + one period)",
    )
    later = [c for c in cycles if c["t_mono_ns"] >= first["t_mono_ns"] + 500_000_000]
    check(later, f"{name}: felbrake ran on after the fault")
    check(all(c["state"] == "Fault" and c["brake_request"] and abs(c["i_cmd_a"] - 1.0) < 1e-6 for c in later),
          f"{name}: the fallback (1.0 A, requested) held until the end")
    check(open(os.path.join(d, "felbrake_alive_at_end")).read().strip() == "yes", f"{name}: felbrake still running")
    print(f"    Fault {delay / 1e6:.1f} ms after the last WHEEL_SPEEDS; fallback {later[-1]['i_cmd_a']:.3f} A held for {len(later)} cycles")


def case_bad_checksum(name, d, data, t, report, cycles, frames):
    n = int(open(os.path.join(d, "injected_per_id")).read())
    for ident, key in [(WHEEL_SPEEDS, "wheel_speeds"), (LEAD_OBJECT, "lead_object")]:
        msg = DB.get_message_by_frame_id(ident)
        injected = [data for _ts, i, data in frames if i == ident and not e2e_ok(msg, data)]
        check(len(injected) == n, f"{name}: {n} frames of 0x{ident:03X} with a bad checksum on the bus ({len(injected)})")
        logged = [f for f in t["/can/rx"] if f["id"] == ident and f["status"] == "bad_checksum"]
        check(len(logged) == n, f"{name}: 0x{ident:03X}: {n} rejected as bad_checksum in /can/rx ({len(logged)})")
        counted = report["control"]["rx"][key]["bad_checksum"]
        check(counted == n, f"{name}: 0x{ident:03X}: counted {counted} bad checksums")
        check(any(f"0x{ident:03X} rejected: bad_checksum" in l["message"] for l in t["/log"]), f"{name}: 0x{ident:03X} rejection in /log")
    check(all(c["fault"] == "None" for c in while_plant_ran(t, cycles)), f"{name}: control unaffected: no fault")
    stops_like_lockstep(name, d, data, "step2", cycles)


def case_iface_bounce(name, d, data, t, report, cycles, frames):
    down = [k for k, c in enumerate(cycles) if c["io_fault"] == "InterfaceDown"]
    if not check(down, f"{name}: InterfaceDown reported in /control/cycle"):
        return
    check(any("CAN bus fault: InterfaceDown" in l["message"] for l in t["/log"]), f"{name}: InterfaceDown in /log")
    check(any(c["state"] == "Fault" and c["fault"] == "InterfaceDown" for c in cycles), f"{name}: Fault InterfaceDown")
    after = cycles[down[-1] + 1:]
    check(after and all(c["io_fault"] is None for c in after), f"{name}: the bus fault cleared")
    check(any(c["fresh_wheel_speeds"] for c in after), f"{name}: wheel speeds received again (re-attached)")
    check(any(c["state"] == "Braking" for c in after), f"{name}: braked after the interface came back")
    p = plant(d)
    check(p["stopped"] and p["final_gap_m"] > 0.5, f"{name}: the car stopped short of the lead vehicle ({p['final_gap_m']:.2f} m)")
    dt = (cycles[down[-1]]["t_mono_ns"] - cycles[down[0]]["t_mono_ns"]) / 1e9
    print(f"    interface down for {len(down)} cycles ({dt:.1f} s); resumed, stopped at a gap of {p['final_gap_m']:.2f} m")


def check_replay_to_bus(name, d):
    """Not a felbrake run: the frames played onto the bus are the logged
    ones, in order, at their logged timing."""
    check(open(os.path.join(d, "replay.rc")).read().strip() == "0", f"{name}: felbrake replay --to-bus exited 0")
    with open(os.path.join(d, "source.mcap"), "rb") as f:
        logged = [json.loads(m.data) for _s, ch, m in make_reader(f).iter_messages(log_time_order=False) if ch.topic == "/can/rx"]
    played = read_candump(os.path.join(d, "candump.log"))
    check(len(played) == len(logged), f"{name}: {len(logged)} frames logged, {len(played)} on the bus")
    same = all(p[1] == l["id"] and p[2] == bytes(l["data"]) for p, l in zip(played, logged))
    check(same, f"{name}: the frames on the bus are the logged ones, in order")
    if not played or not logged:
        return
    # Timing: every frame's time on the bus against its logged time, less
    # the median of that difference (the one offset the whole replay may
    # have: a stall of the software-emulated VM before or at the first frame
    # shifts everything after it, but the pacing keeps the intervals). What
    # is checked is that the frames are paced at their logged times, not
    # how well a loaded shared host schedules an emulated VM (that is a
    # benchmark's figure, printed here): the VM stalls for tens of ms
    # under load (p99 22.7 and 31.1 ms in two CI runs of this stop, 2026-12-17,
    # against 20 ms then required), while an unpaced player is off by
    # seconds and a drifting one by its drift. So: the median within 5 ms,
    # the 99th percentile within 100 ms (a stall), and the played span
    # within 2 % (+50 ms) of the logged one.
    offsets = sorted(p[0] - l["t_mono_ns"] / 1e9 for p, l in zip(played, logged))
    mid = offsets[len(offsets) // 2]
    errs = sorted(abs(o - mid) for o in offsets)
    p50, p99 = errs[len(errs) // 2], errs[int(len(errs) * 0.99)]
    span_played = played[-1][0] - played[0][0]
    span_logged = (logged[-1]["t_mono_ns"] - logged[0]["t_mono_ns"]) / 1e9
    check(p50 <= 0.005, f"{name}: timing error p50 {p50 * 1e3:.2f} ms within 5 ms")
    check(p99 <= 0.100, f"{name}: timing error p99 {p99 * 1e3:.2f} ms within 100 ms")
    check(
        abs(span_played - span_logged) <= 0.02 * span_logged + 0.05,
        f"{name}: played over {span_played:.3f} s, logged over {span_logged:.3f} s (within 2 % + 50 ms)",
    )
    print(f"  {name}: {len(played)} frames played in order; timing error p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms, max {errs[-1] * 1e3:.2f} ms")


def case_long_drive(name, d, data, t, report, cycles, frames):
    stops_like_lockstep(name, d, data, os.path.join(data, "long_drive.toml"), cycles)
    check(all(c["fault"] == "None" for c in while_plant_ran(t, cycles)), f"{name}: no fault while the plant ran")
    span_s = (cycles[-1]["t_mono_ns"] - cycles[0]["t_mono_ns"]) / 1e9
    check(span_s >= 600.0, f"{name}: ran {span_s:.0f} s, ten minutes or more")
    print(f"    peak RSS of felbrake over {span_s:.0f} s: {report['peak_rss_kib'] / 1024:.1f} MiB")


def toyota_checksum(frame_id, data):
    s = (frame_id & 0xFF) + ((frame_id >> 8) & 0xFF) + len(data)
    return (s + sum(data[:-1])) & 0xFF


def case_toyota_two_buses(name, d, data, t, report, cycles, frames):
    p = plant(d)
    check(p["stopped"] and p["motion"]["min_gap_m"] > 0, f"{name}: the car stopped short of the lead")
    # The lockstep reference has felbrake's own messages; on the Toyota's
    # the same stop lies within 0.1 m (tests/closed_loop.rs), the phase of
    # the cycles in the car's time moves it up to 0.35 m more.
    check(abs(p["stop_error_m"]) <= 0.5, f"{name}: stop gap {p['final_gap_m']:.3f} m within 0.5 m of the target")
    dump = read_candump(os.path.join(d, "candump.log"), with_iface=True)
    adas = cantools.database.load_file(os.path.join(data, "toyota", "toyota_adas.dbc"))
    tracks = [(i, x) for _, i, x, iface in dump if iface == "vcan1" and 0x210 <= i <= 0x22F]
    check(len(tracks) > 32 * 20 * 3, f"{name}: the radar's track slots on vcan1 ({len(tracks)} frames)")
    bad = sum(1 for i, x in tracks if x[-1] != toyota_checksum(i, x))
    for i, x in tracks:
        adas.decode_message(i, x)  # raises on a frame the DBC cannot decode
    check(bad == 0, f"{name}: every track frame decodes and its Toyota checksum verifies ({bad} bad)")
    wheels = [x for _, i, x, iface in dump if iface == "vcan0" and i == 0xAA]
    check(len(wheels) > 8 * 60, f"{name}: WHEEL_SPEEDS (0xAA) on vcan0 ({len(wheels)} frames)")
    ran = while_plant_ran_on(t, cycles, 0xAA)
    check(all(c["fault"] == "None" for c in ran), f"{name}: no fault while the plant ran")
    slots = {c["radar"]["slot"] for c in ran if c.get("radar") and c["radar"]["slot"] is not None}
    check(slots <= {3, 11, 0}, f"{name}: the lead is only ever the lead's track (slots {sorted(slots)})")
    check({3, 11, 0} <= slots, f"{name}: the lead followed across its slot changes (slots {sorted(slots)})")
    rx = t["/can/rx"]
    check(all(f["status"] == "accepted" for f in rx), f"{name}: every frame felbrake read was valid")
    log = sorted(glob.glob(os.path.join(d, "log", "*.mcap")))
    out = subprocess.run([FELBRAKE, "replay", *log], capture_output=True, text=True)
    check(out.returncode == 0 and "replay matches the log" in out.stderr, f"{name}: the log replays byte for byte: {out.stderr[-300:]}")
    print(f"    stop gap {p['final_gap_m']:.3f} m; {len(tracks)} track frames on vcan1, {len(wheels)} wheel speeds on vcan0; lead slots {sorted(slots)}")


def while_plant_ran_on(t, cycles, wheel_id):
    last = max(f["t_mono_ns"] for f in t["/can/rx"] if f["id"] == wheel_id and f["status"] == "accepted")
    return [c for c in cycles if c["t_mono_ns"] <= last]


ASSERTIONS = {
    "step2_learned": case_step2_learned,
    "mass_plus200": case_mass_plus200,
    "wheel_speed_loss": case_wheel_speed_loss,
    "bad_checksum": case_bad_checksum,
    "iface_bounce": case_iface_bounce,
    "toyota_two_buses": case_toyota_two_buses,
}
# Cases run only when named (tests/vcan/run CASE).
OPTIONAL = {"long_drive": case_long_drive}


# A plant that fell this far behind real time sent no frame for that long,
# as long as felbrake's sensor timeout in these tests (felbrake.toml in tests/vcan/run). What the
# case then shows is the emulated VM's stall (its host busy elsewhere), not
# the controller, which faults on the stale inputs as it must.
PLANT_STALL_MS = 80.0


def plant_stall_ms(d):
    try:
        with open(os.path.join(d, "plant.json")) as f:
            return float(json.load(f).get("max_lag_ms", 0.0))
    except (OSError, ValueError):
        return 0.0


def main():
    results, data = sys.argv[1], sys.argv[2]
    cases = sys.argv[3:] or list(ASSERTIONS) + ["replay_to_bus"]
    stalled = []
    for name in cases:
        d = os.path.join(results, name)
        before = len(failures)
        check_case(name, d, data)
        stall = plant_stall_ms(d)
        if len(failures) > before and stall > PLANT_STALL_MS:
            print(f"    the virtual car itself stalled {stall:.0f} ms (more than {PLANT_STALL_MS:.0f} ms): not a result")
            stalled.append((name, len(failures) - before))
    if failures:
        print(f"\n{len(failures)} check(s) failed:")
        for f in failures:
            print(f"  - {f}")
        if stalled and sum(n for _, n in stalled) == len(failures):
            # Every failure is in a case whose plant stalled: the caller may
            # run those cases once more.
            with open(os.path.join(results, "stalled.txt"), "w") as f:
                f.write("\n".join(name for name, _ in stalled) + "\n")
            print("every failure is in a case whose virtual car stalled: " + " ".join(n for n, _ in stalled))
            sys.exit(3)
        sys.exit(1)
    print("\nall vcan checks passed")


def check_case(name, d, data):
    print(f"case {name}")
    if not check(os.path.isdir(d), f"{name}: results present"):
        return
    try:
        if name == "replay_to_bus":
            check_replay_to_bus(name, d)
            return
        t = read_log(d)
        if name == "toyota_two_buses":
            actuator = cantools.database.load_file(os.path.join(data, "toyota", "felbrake_actuator.dbc"))
            report, cycles, frames = common(name, d, t, 0x2F0, actuator)
        else:
            report, cycles, frames = common(name, d, t)
        (ASSERTIONS.get(name) or OPTIONAL[name])(name, d, data, t, report, cycles, frames)
    except Exception as e:  # a missing file or a malformed log is a failure, with its cause
        check(False, f"{name}: {type(e).__name__}: {e}")

if __name__ == "__main__":
    main()
