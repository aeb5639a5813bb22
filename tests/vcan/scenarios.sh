#!/bin/sh
# The vcan0 end-to-end cases: felbrake and vplant on a real SocketCAN bus.
# Runs inside the test VM (busybox sh) or directly on a host with vcan.
# Usage: scenarios.sh OUT DATA [CASE...]
#   OUT   where each case's results go (OUT/CASE/)
#   DATA  what tests/vcan/run prepared: felbrake.toml, step1.json, far_lead.toml
# felbrake, vplant, candump, cansend and ip must be on PATH.
set -u
OUT=$1
DATA=$2
shift 2
IFACE=${IFACE:-vcan0}
CASES=${*:-step2_learned mass_plus200 wheel_speed_loss bad_checksum iface_bounce toyota_two_buses replay_to_bus}

say() { echo "[vcan] $*"; }

# vplant on CPU 0 under SCHED_FIFO 70 (felbrake: CPU 1, FIFO 80, from its
# configuration), so that the virtual car keeps its 10 ms frames on time.
VPLANT="vplant"
PLAYER=""
if command -v chrt >/dev/null && command -v taskset >/dev/null && [ "$(grep -c ^processor /proc/cpuinfo)" -ge 2 ]; then
    VPLANT="taskset -c 0 chrt -f 70 vplant"
    PLAYER="taskset -c 0 chrt -f 70"
fi

vcan_up() {
    ip link show "$IFACE" >/dev/null 2>&1 || ip link add dev "$IFACE" type vcan || return 1
    ip link set "$IFACE" up
}

# start_felbrake DIR SCENARIO [CONFIG]: felbrake on $IFACE with the
# scenario's controller settings (a built-in name: its file, copied to $DATA
# by tests/vcan/run; or a file) and the weights learned in the lockstep
# runs; CONFIG another configuration in $DATA.
start_felbrake() {
    cp "$DATA/step1.json" "$1/weights.json"
    sc=$2
    case $sc in */*) ;; *) sc=$DATA/$sc.toml ;; esac
    felbrake run --config "$DATA/${3:-felbrake.toml}" --interface "$IFACE" --controller-from "$sc" \
        --weights "$1/weights.json" --log-dir "$1/log" --log-prefix felbrake \
        --report-json "$1/report.json" >"$1/felbrake.out" 2>"$1/felbrake.err" &
    FB=$!
    # READY: the loop runs once the first MCAP file exists and a second has passed.
    i=0
    while [ ! -e "$1/log/felbrake-001.mcap" ] && [ $i -lt 50 ]; do sleep 0.1; i=$((i + 1)); done
    sleep 1
}

start_candump() {
    (cd "$1" && exec candump -l -D "$IFACE" ${2:-}) &
    CD=$!
    sleep 0.2
}

stop_all() {
    d=$1
    if kill -0 "$FB" 2>/dev/null; then echo yes >"$d/felbrake_alive_at_end"; else echo no >"$d/felbrake_alive_at_end"; fi
    # Where felbrake's memory is, for BENCHMARKS.md's peak-RSS figures.
    cat "/proc/$FB/smaps" >"$d/felbrake.smaps" 2>/dev/null || true
    kill -TERM "$FB" 2>/dev/null
    wait "$FB"
    echo $? >"$d/felbrake.rc"
    kill -INT "$CD" 2>/dev/null
    wait "$CD" 2>/dev/null
    for f in "$d"/candump-*.log; do [ -e "$f" ] && mv "$f" "$d/candump.log"; done
}

# plant DIR SCENARIO: vplant in the foreground until its scenario ends.
plant() {
    $VPLANT --iface "$IFACE" --scenario "$2" --truth "$1/truth.csv" --summary-json "$1/plant.json" \
        >"$1/vplant.out" 2>"$1/vplant.err"
    echo $? >"$1/vplant.rc"
}

run_case() {
    name=$1
    d=/tmp/vcan-cases/$name
    rm -rf "$d"
    mkdir -p "$d/log"
    vcan_up || { say "cannot create $IFACE"; return 1; }
    say "case $name"
    if [ "$name" = toyota_two_buses ]; then
        IFACE=vcan1 vcan_up || { say "cannot create vcan1"; return 1; }
        start_candump "$d" vcan1
    else
        start_candump "$d"
    fi
    case $name in
    toyota_two_buses)
        start_felbrake "$d" "$DATA/toyota_busy.toml" felbrake-toyota.toml
        $VPLANT --profile "$DATA/toyota/profile.toml" --iface pt="$IFACE" --iface radar=vcan1 \
            --scenario "$DATA/toyota_busy.toml" --truth "$d/truth.csv" --summary-json "$d/plant.json" \
            >"$d/vplant.out" 2>"$d/vplant.err"
        echo $? >"$d/vplant.rc"
        ;;
    step2_learned)
        start_felbrake "$d" step2
        plant "$d" step2
        ;;
    mass_plus200)
        start_felbrake "$d" mass_plus200
        plant "$d" mass_plus200
        ;;
    wheel_speed_loss)
        # vplant dies mid-braking: braking starts at 0.3 s of its scenario.
        start_felbrake "$d" step2
        $VPLANT --iface "$IFACE" --scenario step2 >"$d/vplant.out" 2>"$d/vplant.err" &
        VP=$!
        sleep 3
        kill -KILL "$VP"
        wait "$VP" 2>/dev/null
        date +%s >"$d/killed_at"
        sleep 3
        ;;
    bad_checksum)
        start_felbrake "$d" step2
        plant "$d" step2 &
        PL=$!
        sleep 1
        # WHEEL_SPEEDS and LEAD_OBJECT with a checksum byte that is wrong
        # for their payload (check.py verifies that it is).
        n=0
        while [ $n -lt 10 ]; do
            cansend "$IFACE" 1A0#55$((n % 10))1E803E803E803
            cansend "$IFACE" 1B0#AA$((n % 10))1D00700000000
            n=$((n + 1))
            sleep 0.05
        done
        echo 10 >"$d/injected_per_id"
        wait "$PL"
        ;;
    long_drive)
        # Ten minutes on the bus (peak RSS over a long run, BENCHMARKS.md).
        start_felbrake "$d" "$DATA/long_drive.toml"
        plant "$d" "$DATA/long_drive.toml"
        ;;
    iface_bounce)
        start_felbrake "$d" "$DATA/far_lead.toml"
        plant "$d" "$DATA/far_lead.toml" &
        PL=$!
        sleep 1.5
        ip link set "$IFACE" down
        sleep 1
        ip link set "$IFACE" up
        wait "$PL"
        ;;
    replay_to_bus)
        # felbrake replay --to-bus plays step2_learned's received frames
        # onto the bus again; candump records them.
        src=$OUT/step2_learned/log/felbrake-001.mcap
        [ -e "$src" ] || { say "replay_to_bus needs the step2_learned case first"; return 1; }
        cp "$src" "$d/source.mcap"
        $PLAYER felbrake replay --to-bus "$IFACE" "$d/source.mcap" >"$d/replay.out" 2>"$d/replay.err"
        echo $? >"$d/replay.rc"
        sleep 0.3
        kill -INT "$CD" 2>/dev/null
        wait "$CD" 2>/dev/null
        for f in "$d"/candump-*.log; do [ -e "$f" ] && mv "$f" "$d/candump.log"; done
        mkdir -p "$OUT/$name"
        cp -r "$d/." "$OUT/$name/"
        say "case $name done"
        return 0
        ;;
    *)
        say "unknown case $name"
        return 1
        ;;
    esac
    sleep 0.5
    stop_all "$d"
    mkdir -p "$OUT/$name"
    cp -r "$d/." "$OUT/$name/"
    say "case $name done"
}

for c in $CASES; do
    run_case "$c"
done
