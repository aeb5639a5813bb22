#!/usr/bin/env bash
# felbrake as an unprivileged user: without CAP_SYS_NICE and CAP_IPC_LOCK it
# refuses and names them (unless allowed to run without real time); with
# exactly those two capabilities (as the systemd unit grants them) it runs
# under SCHED_FIFO with its memory locked. Needs root (to switch users) and
# setpriv (util-linux); skipped otherwise. The refusal is checked on the
# program for the car (felbrake), which refuses before it opens its bus;
# running needs a bus, so the runs are `felbrake-lab run --sim`, the same
# loop and the same real-time set-up on the in-process car.
# Usage: tests/privileges.sh path/to/felbrake path/to/felbrake-lab
set -euo pipefail
bin=$(readlink -f "${1:-target/release/felbrake}")
lab=$(readlink -f "${2:-target/release/felbrake-lab}")
if [[ $(id -u) != 0 ]] || ! command -v setpriv >/dev/null; then
    echo "privileges: skipped (needs root and setpriv)"
    exit 0
fi
t=$(mktemp -d)
trap 'rm -rf "$t"' EXIT
chmod 0755 "$t"
install -m 0755 "$bin" "$t/felbrake"
install -m 0755 "$lab" "$t/felbrake-lab"
mkdir -m 0777 "$t/work"
cat >"$t/felbrake.toml" <<TOML
[controller]
hold_enabled = false
[log]
dir = "$t/work/log"
[paths]
weights = "$t/work/w.json"
TOML
chmod 0644 "$t/felbrake.toml"
as_nobody() { setpriv --reuid=65534 --regid=65534 --clear-groups "$@"; }
ecu=("$t/felbrake" run -c "$t/felbrake.toml" --max-cycles 5 --report-json "$t/work/r.json")
run=("$t/felbrake-lab" run -c "$t/felbrake.toml" --sim step2 --realtime --max-cycles 5 --report-json "$t/work/r.json")

# 1. No capabilities: refused, naming the privilege and the remedy (both
#    programs; the car's before it opens its CAN interface).
for cmd in ecu run; do
    declare -n c=$cmd
    if out=$(as_nobody --inh-caps=-all "${c[@]}" 2>&1); then
        echo "privileges: FAIL: $cmd ran without CAP_SYS_NICE/CAP_IPC_LOCK"; exit 1
    fi
    grep -q "CAP_IPC_LOCK" <<<"$out" && grep -q "systemd/felbrake.service" <<<"$out" \
        || { echo "privileges: FAIL: the refusal does not name the privilege:"; echo "$out"; exit 1; }
    unset -n c
done
echo "privileges: without capabilities: felbrake and felbrake-lab refuse, naming CAP_IPC_LOCK and the unit"

# 2. Allowed to run without real time: one warning each, and it runs.
out=$(as_nobody --inh-caps=-all "${run[@]}" --allow-non-realtime 2>&1)
grep -q "running on without real time" <<<"$out" || { echo "$out"; exit 1; }
python3 -c "import json,sys; r=json.load(open('$t/work/r.json')); sys.exit(0 if not r['fifo'] and r['control']['cycles']==5 else 1)"
echo "privileges: --allow-non-realtime: warned and ran 5 cycles without SCHED_FIFO"

# 3. Exactly CAP_SYS_NICE and CAP_IPC_LOCK, as the unit grants them.
as_nobody --inh-caps=-all,+sys_nice,+ipc_lock --ambient-caps=-all,+sys_nice,+ipc_lock "${run[@]}" >/dev/null 2>&1 \
    || { echo "privileges: FAIL: did not run with CAP_SYS_NICE and CAP_IPC_LOCK"; exit 1; }
python3 -c "import json,sys; r=json.load(open('$t/work/r.json')); sys.exit(0 if r['fifo'] and r['memory_locked'] else 1)" \
    || { echo "privileges: FAIL: capabilities given but no SCHED_FIFO or mlock"; exit 1; }
echo "privileges: as nobody with CAP_SYS_NICE + CAP_IPC_LOCK only: SCHED_FIFO and locked memory"
