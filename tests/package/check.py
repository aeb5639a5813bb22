#!/usr/bin/env python3
"""Judges what the package test VM brought back (tests/package/run).

RESULTS/facts.txt holds `key value` lines that tests/package/vmtest.sh
recorded inside the VM, under systemd as PID 1; each is checked against
what a Debian user of felbrake's package expects (see EXPECT below). Then
the MCAP logs of the four runs: the two that systemd stopped are finished
and pass the schema checks; the two that the watchdog and SIGKILL ended
replay up to their last whole chunk; `felbrake replay` reproduces every one.
The exposure score of `systemd-analyze security` on the running system must
be 2.0 or less and the figure README.md states.

Usage: check.py RESULTS
"""

import glob
import os
import re
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "tests"))
import check_mcap  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

FELBRAKE = os.environ.get("FELBRAKE", os.path.join(ROOT, "target", "release", "felbrake"))
# CAP_IPC_LOCK (14) and CAP_SYS_NICE (23), nothing else.
CAPS = f"{(1 << 14) | (1 << 23):016x}"
WATCHDOG_S = 2.0  # felbrake.service: WatchdogSec
RESTART_S = 1.0  # RestartSec
STOP_TIMEOUT_S = 10.0  # TimeoutStopSec

failures = []


def check(cond, what):
    print(f"  {'ok  ' if cond else 'FAIL'} {what}")
    if not cond:
        failures.append(what)
    return cond


def number(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def seconds_within(v, limit):
    x = number(v)
    return x is not None and x <= limit


# key: (predicate, what it means)
EXPECT = {
    "pid1": (lambda v: v == "systemd", "systemd is PID 1"),
    "install.rc": (lambda v: v == "0", "apt install ./felbrake_0.0.9-1_amd64.deb succeeds"),
    "install.version": (lambda v: v == "0.0.9-1", "the older version is installed"),
    "install.user": (
        lambda v: v == "felbrake:/var/lib/felbrake:/usr/sbin/nologin",
        "the system user felbrake exists (home /var/lib/felbrake, no login shell)",
    ),
    "install.state_dir": (lambda v: v == "felbrake:felbrake:750", "/var/lib/felbrake owned by felbrake, 0750"),
    "install.log_dir": (lambda v: v == "felbrake:felbrake:750", "/var/log/felbrake owned by felbrake, 0750"),
    "install.enabled": (lambda v: v == "disabled", "installing does not enable the service"),
    "install.active": (lambda v: v == "inactive", "installing does not start the service"),
    "install.dma_latency": (lambda v: v == "felbrake:660", "the udev rule gives group felbrake /dev/cpu_dma_latency"),
    "networkd.vcan0_up_s": (lambda v: seconds_within(v, 30), "systemd-networkd creates vcan0 from the packaged .netdev"),
    "vplant.install_rc": (lambda v: v == "0", "apt install ./felbrake-vplant_*.deb succeeds"),
    "vplant.enabled_after_install": (lambda v: v == "disabled", "installing it enables no instance"),
    "vplant.active": (lambda v: v == "active", "felbrake-vplant@vcan0 runs on vcan0"),
    "vplant.policy": (lambda v: v == "SCHED_FIFO", "under SCHED_FIFO, set by systemd"),
    "vplant.user_is_dynamic": (lambda v: v == "yes", "as a dynamic user"),
    "start.rc": (lambda v: v == "0", "systemctl enable --now felbrake succeeds"),
    "start.active": (lambda v: v == "active/running", "READY=1 reached: active/running, not activating"),
    "start.enabled": (lambda v: v == "enabled", "the service is enabled"),
    "run1.user": (lambda v: v == "felbrake", "the process runs as user felbrake"),
    "run1.group": (lambda v: v == "felbrake", "and group felbrake"),
    "run1.fifo_threads": (lambda v: v == "1", "exactly one thread under SCHED_FIFO"),
    "run1.fifo_priority": (lambda v: v == "80", "at the configured loop.priority 80"),
    "run1.main_policy": (lambda v: v == "SCHED_OTHER", "the main thread stays SCHED_OTHER"),
    "run1.CapEff": (lambda v: v == CAPS, "effective capabilities: CAP_SYS_NICE and CAP_IPC_LOCK only"),
    "run1.CapPrm": (lambda v: v == CAPS, "permitted capabilities: the same two"),
    "run1.CapAmb": (lambda v: v == CAPS, "ambient capabilities: the same two"),
    "run1.CapBnd": (lambda v: v == CAPS, "bounding set: the same two"),
    "run1.NoNewPrivs": (lambda v: v == "1", "no new privileges"),
    "run1.vplant_active": (lambda v: v == "active", "vplant still running alongside"),
    "stop.s": (lambda v: seconds_within(v, STOP_TIMEOUT_S), f"systemctl stop returns within TimeoutStopSec ({STOP_TIMEOUT_S:.0f} s)"),
    "stop.result": (lambda v: v == "success", "the stop is a success"),
    "stop.exit_status": (lambda v: v == "0", "felbrake exits 0 on SIGTERM"),
    "stop.weights": (lambda v: v.startswith("felbrake:") and v != "felbrake:0", "the weights are saved, as felbrake"),
    "watchdog.restart_s": (
        lambda v: seconds_within(v, WATCHDOG_S + RESTART_S + 10),
        "a SIGSTOPped felbrake is killed by the watchdog and restarted",
    ),
    "watchdog.restarts": (lambda v: v == "1", "one restart (NRestarts)"),
    "watchdog.result_note": (lambda v: (number(v) or 0) >= 1, "the journal says: Watchdog timeout"),
    "kill.restart_s": (lambda v: seconds_within(v, RESTART_S + 10), "a SIGKILLed felbrake is restarted (Restart=on-failure)"),
    "kill.restarts": (lambda v: v == "1", "one restart (NRestarts)"),
    "kill.journal": (lambda v: (number(v) or 0) >= 1, "the journal says: status=9/KILL"),
    "run4.user": (lambda v: v == "felbrake", "the restarted process runs as felbrake"),
    "run4.fifo_threads": (lambda v: v == "1", "with its SCHED_FIFO thread"),
    "run4.CapEff": (lambda v: v == CAPS, "and the same two capabilities"),
    "stop2.result": (lambda v: v == "success", "the last stop is a success"),
    "journal.felbrake_lines": (lambda v: (number(v) or 0) > 0, "journald carries felbrake's own lines"),
    "logs.count": (lambda v: v == "4", "four runs, four MCAP logs: none overwritten by a restart"),
    "upgrade.rc": (lambda v: v == "0", "the upgrade to the new version succeeds"),
    "upgrade.version": (lambda v: re.fullmatch(r"\d+\.\d+\.\d+-\d+", v) is not None and v != "0.0.9-1", "the new version is installed"),
    "upgrade.active": (lambda v: v == "inactive", "an upgrade does not start a stopped service"),
    "upgrade.enabled": (lambda v: v == "enabled", "nor disable an enabled one"),
    "upgrade.config_kept": (lambda v: v == "yes", "the edited configuration is kept"),
    "upgrade.weights_kept": (lambda v: v == "yes", "the learned weights are kept"),
    "upgrade.no_dpkg_new": (lambda v: v.split() == ["felbrake.toml"], "no .dpkg-new or .dpkg-old beside the configuration"),
    "upgrade_running.rc": (lambda v: v == "0", "an upgrade with the service running succeeds"),
    "upgrade_running.restarted": (lambda v: number(v) is not None, "and restarts the service on the new binary"),
    "remove.rc": (lambda v: v == "0", "apt-get remove succeeds"),
    "remove.status": (lambda v: v == "rc", "the package is removed, its configuration files left (rc)"),
    "remove.binary": (lambda v: v == "gone", "the binary is gone"),
    "remove.config": (lambda v: v == "kept", "the configuration is kept"),
    "remove.weights": (lambda v: v == "kept", "the learned weights are kept"),
    "remove.logs": (lambda v: v == "6", "the logs are kept (six runs: two more in the upgrade)"),
    "remove.active": (lambda v: v == "inactive", "the service is not running"),
    "purge.rc": (lambda v: v == "0", "apt-get purge succeeds"),
    "purge.status": (lambda v: v in ("", "un"), "the package is gone"),
    "purge.etc": (lambda v: v == "gone", "/etc/felbrake is gone"),
    "purge.state": (lambda v: v == "gone", "/var/lib/felbrake is gone"),
    "purge.logs": (lambda v: v == "gone", "/var/log/felbrake is gone"),
    "purge.unit": (lambda v: v == "gone", "the unit is gone"),
    "purge.user": (lambda v: v == "kept", "the system user stays, as Debian leaves system users"),
    "vplant.purge_rc": (lambda v: v == "0", "apt-get purge felbrake-vplant succeeds"),
    "vplant.after_purge": (lambda v: v in ("inactive", "failed"), "its running instance was stopped"),
    "vplant.binary_after_purge": (lambda v: v == "gone", "vplant is gone"),
}


def read_facts(path):
    facts = {}
    with open(path) as f:
        for line in f:
            key, _, value = line.rstrip("\n").partition(" ")
            facts.setdefault(key, value)
    return facts


def check_facts(facts):
    for key, (pred, what) in EXPECT.items():
        v = facts.get(key)
        check(v is not None and pred(v), f"{what} [{key} = {v!r}]")
    for run in ("run1", "run4"):
        lck, rss = number(facts.get(f"{run}.VmLck")), number(facts.get(f"{run}.VmRSS"))
        # VmLck counts the locked address space, reserved arenas included;
        # all that is resident must be in it.
        check(lck is not None and rss is not None and lck >= rss > 0, f"{run}: memory locked (VmLck {lck} kB, VmRSS {rss} kB)")
    watchdog = number(facts.get("watchdog.restart_s"))
    if watchdog is not None:
        print(f"  ..   watchdog: SIGSTOP to active again in {watchdog:.1f} s")


def check_security(results):
    score = number(read_facts(os.path.join(results, "facts.txt")).get("security"))
    check(score is not None and score <= 2.0, f"systemd-analyze security on the running system: {score} (at most 2.0)")
    readme = open(os.path.join(ROOT, "README.md")).read()
    m = re.search(r"on the running system\s+\(tests/package/run\):\s+\*\*([0-9.]+) ", readme)
    check(
        m is not None and score is not None and abs(float(m.group(1)) - score) < 0.05,
        f"README.md states the running system's score ({m.group(1) if m else 'nothing'} against {score})",
    )


def check_logs(results):
    files = sorted(glob.glob(os.path.join(results, "logs", "*.mcap")))
    finished = 0
    for p in files:
        name = os.path.basename(p)
        with open(p, "rb") as f:
            try:
                done = make_reader(f).get_summary() is not None
            except Exception:  # an unfinished file has no summary to read
                done = False
        if done:
            finished += 1
            check_mcap.check(p)
        r = subprocess.run([FELBRAKE, "replay", p], capture_output=True, text=True)
        verdict = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.startswith("replay matches the log")]
        said = verdict[0] if verdict else (r.stderr.strip().splitlines() or ["nothing"])[-1]
        check(r.returncode == 0 and bool(verdict), f"{name} ({'finished' if done else 'ended by a kill'}): {said}")
    check(finished == 2, f"the two runs systemd stopped left finished logs ({finished})")


def main():
    results = sys.argv[1]
    print("[package] what the VM saw, under systemd as PID 1:")
    facts = read_facts(os.path.join(results, "facts.txt"))
    check_facts(facts)
    check_security(results)
    print("[package] the runs' MCAP logs:")
    check_logs(results)
    if failures:
        print(f"[package] {len(failures)} check(s) failed; see {results}/vmtest.log")
        sys.exit(1)
    print("[package] every check passed")


if __name__ == "__main__":
    main()
