#!/bin/bash
# Inside the package test VM, with systemd as PID 1 (tests/package/run):
# installs felbrake's Debian package as its user would, runs the service
# with vplant on vcan0, then provokes what only a real systemd shows (the
# watchdog, Restart=, stop) and upgrades, removes and purges the package.
# Records what it saw in /results (facts.txt: `key value` lines, plus the
# journal, the logs and the weights); tests/package/check.py judges them
# on the host. Every step is bounded in time; a step that fails is
# recorded and the script goes on, so that the report names all failures.
set -u
export DEBIAN_FRONTEND=noninteractive
R=/results
T=/opt/felbrake-test
mkdir -p "$R"
exec >"$R/vmtest.log" 2>&1
fact() { echo "$1 $2" >>"$R/facts.txt"; echo "fact: $1 $2"; }
say() { echo "== $(date +%T.%N | cut -c1-12) $*"; }
prop() { systemctl show felbrake -p "$1" --value; }
# since T0: seconds from T0 (a `date +%s.%N`) to now, to 0.1 s.
since() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f\n", b - a }'; }
# wait_for SECONDS COMMAND...: until COMMAND succeeds; prints the seconds taken.
wait_for() {
    local limit=$1 t0
    shift
    t0=$(date +%s.%N)
    while :; do
        if "$@" >/dev/null 2>&1; then
            since "$t0"
            return 0
        fi
        if awk -v s="$(since "$t0")" -v l="$limit" 'BEGIN { exit !(s > l) }'; then
            echo timeout
            return 1
        fi
        sleep 0.2
    done
}
active_with_new_pid() { [ "$(prop ActiveState)" = active ] && [ "$(prop MainPID)" != "$1" ] && [ "$(prop MainPID)" != 0 ]; }
# process_facts PREFIX PID: who the process runs as, its threads' policies,
# locked memory, capabilities.
process_facts() {
    local p=$1 pid=$2 tid fifo=0
    fact "$p.user" "$(stat -c %U "/proc/$pid")"
    fact "$p.group" "$(stat -c %G "/proc/$pid")"
    for tid in $(ls "/proc/$pid/task"); do
        line=$(chrt -p "$tid" | tr '\n' ' ')
        echo "thread $tid $(cat "/proc/$pid/task/$tid/comm"): $line"
        case $line in
        *SCHED_FIFO*)
            fifo=$((fifo + 1))
            fact "$p.fifo_thread" "$(cat "/proc/$pid/task/$tid/comm")"
            fact "$p.fifo_priority" "$(echo "$line" | sed -n 's/.*priority: *\([0-9]*\).*/\1/p')"
            ;;
        esac
    done
    fact "$p.fifo_threads" "$fifo"
    fact "$p.main_policy" "$(chrt -p "$pid" | sed -n 's/.*policy: *//p' | head -1 | tr -d ' ')"
    for k in VmLck VmRSS CapEff CapPrm CapAmb CapBnd NoNewPrivs; do
        fact "$p.$k" "$(awk -v k="$k:" '$1 == k { print $2 }' "/proc/$pid/status")"
    done
}

say "kernel $(uname -r), systemd $(systemctl --version | head -1)"
fact pid1 "$(cat /proc/1/comm)"

# --- install, as the README says ------------------------------------------
say "apt install ./felbrake (the older version, to upgrade from later)"
old=$(ls $T/old/felbrake_*.deb)
new=$(ls $T/new/felbrake_*.deb)
apt-get install -y "$old" </dev/null
fact install.rc $?
fact install.version "$(dpkg-query -W -f '${Version}' felbrake)"
fact install.user "$(getent passwd felbrake | cut -d: -f1,6,7)"
fact install.state_dir "$(stat -c %U:%G:%a /var/lib/felbrake)"
fact install.log_dir "$(stat -c %U:%G:%a /var/log/felbrake)"
fact install.enabled "$(systemctl is-enabled felbrake)"
fact install.active "$(systemctl is-active felbrake)"
fact install.dma_latency "$(stat -c %G:%a /dev/cpu_dma_latency)"
fact install.unit "$(systemctl show felbrake -p FragmentPath --value)"

say "configure: the interface, and the bench's CAN timeouts"
cfg=/etc/felbrake/felbrake.toml
sed -i -e 's/^interface = "can0"/interface = "vcan0"/' \
    -e 's/^timeout_wheel_speeds_ms = 30 /timeout_wheel_speeds_ms = 80 /' \
    -e 's/^timeout_brake_pressure_ms = 30 /timeout_brake_pressure_ms = 80 /' "$cfg"
grep -E '^(interface|timeout_wheel_speeds_ms|timeout_brake_pressure_ms) ' "$cfg"
cp /usr/share/doc/felbrake/examples/80-vcan0.netdev /usr/share/doc/felbrake/examples/80-vcan0.network /etc/systemd/network/
systemctl enable --now systemd-networkd
fact networkd.vcan0_up_s "$(wait_for 30 sh -c 'ip link show vcan0 | grep -q "UP,LOWER_UP"')"
ip -d link show vcan0
networkctl list --no-pager

say "apt install ./felbrake-vplant; felbrake-vplant@vcan0 (the bench's virtual car)"
apt-get install -y $T/vplant/felbrake-vplant_*.deb </dev/null
fact vplant.install_rc $?
fact vplant.enabled_after_install "$(systemctl is-enabled felbrake-vplant@vcan0)"
echo "VPLANT_SCENARIO=$T/bench.toml" >/etc/default/felbrake-vplant
systemctl start felbrake-vplant@vcan0
sleep 1
fact vplant.active "$(systemctl is-active felbrake-vplant@vcan0)"
vpid=$(systemctl show felbrake-vplant@vcan0 -p MainPID --value)
fact vplant.policy "$(chrt -p "$vpid" | sed -n '1s/.*policy: *//p' | tr -d ' ')"
fact vplant.user_is_dynamic "$([ "$(stat -c %u "/proc/$vpid")" -ge 61184 ] && echo yes || echo no)"

# --- the service ------------------------------------------------------------
say "systemctl enable --now felbrake"
t0=$(date +%s.%N)
systemctl enable --now felbrake
fact start.rc $?
fact start.s "$(since "$t0")"
fact start.active "$(prop ActiveState)/$(prop SubState)"
fact start.enabled "$(systemctl is-enabled felbrake)"
pid=$(prop MainPID)
fact start.pid "$pid"
process_facts run1 "$pid"
sleep 5
fact run1.vplant_active "$(systemctl is-active felbrake-vplant@vcan0)"

say "systemctl stop felbrake"
t0=$(date +%s.%N)
systemctl stop felbrake
fact stop.s "$(since "$t0")"
fact stop.result "$(prop Result)"
fact stop.exit_status "$(prop ExecMainStatus)"
fact stop.weights "$(stat -c %U:%s /var/lib/felbrake/weights.json 2>/dev/null || echo missing)"
ls -l /var/log/felbrake

say "start again; then SIGSTOP: the watchdog"
systemctl start felbrake
pid=$(prop MainPID)
fact watchdog.pid_before "$pid"
restarts=$(prop NRestarts)
# A loop that ran, then hung: past the first log flush (1 s), so that the
# log it leaves has cycles to replay.
sleep 2.5
kill -STOP "$pid"
fact watchdog.restart_s "$(wait_for 60 active_with_new_pid "$pid")"
fact watchdog.restarts "$(($(prop NRestarts) - restarts))"
fact watchdog.result_note "$(journalctl -u felbrake -o cat --no-pager | grep -c 'Watchdog timeout')"
sleep 2

say "SIGKILL: Restart=on-failure"
pid=$(prop MainPID)
restarts=$(prop NRestarts)
kill -KILL "$pid"
fact kill.restart_s "$(wait_for 30 active_with_new_pid "$pid")"
fact kill.restarts "$(($(prop NRestarts) - restarts))"
fact kill.journal "$(journalctl -u felbrake -o cat --no-pager | grep -c 'status=9/KILL')"
sleep 3
process_facts run4 "$(prop MainPID)"

say "systemd-analyze security felbrake (running)"
systemd-analyze security felbrake --no-pager >"$R/security.txt" 2>&1
fact security "$(sed -n 's/.*Overall exposure level for felbrake.service: *\([0-9.]*\).*/\1/p' "$R/security.txt")"

say "systemctl stop; the logs and weights of all four runs"
systemctl stop felbrake
fact stop2.result "$(prop Result)"
journalctl -u felbrake -o short-monotonic --no-pager >"$R/journal.txt"
fact journal.felbrake_lines "$(journalctl -u felbrake -o cat --no-pager _COMM=felbrake | wc -l)"
mkdir -p "$R/logs"
cp /var/log/felbrake/*.mcap "$R/logs/"
fact logs.count "$(ls /var/log/felbrake/*.mcap | wc -l)"
cp /var/lib/felbrake/weights.json "$R/weights-before-upgrade.json"
sum_w=$(md5sum </var/lib/felbrake/weights.json)
sum_c=$(md5sum <"$cfg")

# --- upgrade, remove, purge ----------------------------------------------------
say "upgrade with the service stopped"
apt-get install -y "$new" </dev/null
fact upgrade.rc $?
fact upgrade.version "$(dpkg-query -W -f '${Version}' felbrake)"
fact upgrade.active "$(systemctl is-active felbrake)"
fact upgrade.enabled "$(systemctl is-enabled felbrake)"
fact upgrade.config_kept "$([ "$(md5sum <"$cfg")" = "$sum_c" ] && echo yes || echo no)"
fact upgrade.weights_kept "$([ "$(md5sum </var/lib/felbrake/weights.json)" = "$sum_w" ] && echo yes || echo no)"
fact upgrade.no_dpkg_new "$(ls /etc/felbrake/ | tr '\n' ' ')"

say "upgrade (reinstall) with the service running: restarted on the new binary"
systemctl start felbrake
pid=$(prop MainPID)
apt-get install -y --reinstall "$new" </dev/null
fact upgrade_running.rc $?
fact upgrade_running.restarted "$(wait_for 20 active_with_new_pid "$pid")"
systemctl stop felbrake

say "apt-get remove"
apt-get remove -y felbrake </dev/null
fact remove.rc $?
fact remove.status "$(dpkg-query -W -f '${db:Status-Abbrev}' felbrake | tr -d ' ')"
fact remove.binary "$([ -e /usr/bin/felbrake ] && echo present || echo gone)"
fact remove.config "$([ "$(md5sum <"$cfg")" = "$sum_c" ] && echo kept || echo lost)"
fact remove.weights "$([ -e /var/lib/felbrake/weights.json ] && echo kept || echo lost)"
fact remove.logs "$(ls /var/log/felbrake/*.mcap 2>/dev/null | wc -l)"
fact remove.active "$(systemctl is-active felbrake)"

say "apt-get purge"
apt-get purge -y felbrake </dev/null
fact purge.rc $?
fact purge.status "$(dpkg-query -W -f '${db:Status-Abbrev}' felbrake 2>/dev/null | tr -d ' ' || true)"
fact purge.etc "$([ -e /etc/felbrake ] && echo present || echo gone)"
fact purge.state "$([ -e /var/lib/felbrake ] && echo present || echo gone)"
fact purge.logs "$([ -e /var/log/felbrake ] && echo present || echo gone)"
fact purge.unit "$([ -e /usr/lib/systemd/system/felbrake.service ] && echo present || echo gone)"
fact purge.user "$(getent passwd felbrake >/dev/null && echo kept || echo removed)"

say "apt-get purge felbrake-vplant: its running instance stops"
apt-get purge -y felbrake-vplant </dev/null
fact vplant.purge_rc $?
fact vplant.after_purge "$(systemctl is-active felbrake-vplant@vcan0)"
fact vplant.binary_after_purge "$([ -e /usr/bin/vplant ] && echo present || echo gone)"
journalctl -b -o short-monotonic --no-pager >"$R/journal-all.txt"
fact done yes
sync
