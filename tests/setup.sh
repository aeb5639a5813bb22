# Sourced by tests/run and tests/vcan/run: what the tests need beyond the
# Rust toolchain, set up on first use.
#
# - Debian packages: systemd (systemd-analyze), can-utils (log2asc, candump),
#   fonts-dejavu-core (the figures' font), python3-venv. Installed with
#   apt-get when this runs as root; otherwise the exact apt-get line is
#   printed and the tests stop.
# - Python tools: a virtual environment of their own in target/test-venv,
#   from the pinned tests/requirements.txt (re-made when that file changes),
#   put first on PATH, so that `python3` in the tests is that one.

felbrake_setup() {
    local root need=() venv stamp want
    root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
    command -v systemd-analyze >/dev/null || need+=(systemd)
    command -v log2asc >/dev/null || need+=(can-utils)
    [ -e /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || need+=(fonts-dejavu-core)
    python3 -c 'import ensurepip, venv' 2>/dev/null || need+=(python3-venv)
    if ((${#need[@]})); then
        if [ "$(id -u)" -eq 0 ]; then
            echo "[setup] installing ${need[*]}"
            DEBIAN_FRONTEND=noninteractive apt-get update -qq
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
        else
            echo "the tests need Debian packages that are not installed; as root:" >&2
            echo "  apt-get install --no-install-recommends ${need[*]}" >&2
            return 1
        fi
    fi
    venv=$root/target/test-venv
    stamp=$venv/requirements.txt
    if ! cmp -s "$root/tests/requirements.txt" "$stamp"; then
        echo "[setup] Python tools into $venv (tests/requirements.txt)"
        rm -rf "$venv"
        python3 -m venv "$venv"
        "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$root/tests/requirements.txt"
        cp "$root/tests/requirements.txt" "$stamp"
    fi
    want=$venv/bin
    case ":$PATH:" in
    *":$want:"*) ;;
    *) export PATH="$want:$PATH" ;;
    esac
}
felbrake_setup
