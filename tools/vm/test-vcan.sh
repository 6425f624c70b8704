#!/usr/bin/env bash
# test-vcan: the real-SocketCAN tests (`make test-vcan`): the daemon, vcan-sim and candump as separate
# processes on a kernel vcan0; faults (flood, link down/up, simulator killed); the unit under systemd.
#
# - This host's kernel has a usable vcan0 (or TORQUECOMP_VCAN names an interface): they run directly on
#   it (tests/test_vm_socketcan.py, test_vcan_daemon.py, test_vcan_faults.py; test_vcan_systemd.py only
#   with systemd as PID 1 and TORQUECOMP_SYSTEMD_TEST=1, as it installs units).
# - Otherwise: tools/vm/vcan-vm.sh setup (Debian packages, when root with the registry), then two QEMU
#   guests with Debian's kernel, each stopped by its own time limit: one runs the bus tests on a virtual
#   clock, one boots systemd as PID 1 for the unit tests (tests/test_vm_vcan_suite.py reports them all).
#
# Arguments go to pytest. Exit status: pytest's; 77 (one line on stderr) when neither way is possible.
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
cd "$REPO"
PY=${PYTHON:-$REPO/.venv/bin/python}
[[ -x $PY ]] || { echo "test-vcan: no $PY (make setup)" >&2; exit 2; }
DIRECT=(tests/test_vm_socketcan.py tests/test_vcan_daemon.py tests/test_vcan_faults.py tests/test_vcan_systemd.py)

if [[ -n ${TORQUECOMP_VCAN:-} ]] || "$PY" "$HERE/harness.py" check-host >/dev/null 2>&1; then
    echo "test-vcan: this kernel has ${TORQUECOMP_VCAN:-vcan0}: running the tests directly" >&2
    exec "$PY" -m pytest -rfEsx "${DIRECT[@]}" "$@"
fi

rc=0
"$HERE/vcan-vm.sh" setup >/dev/null || rc=$? # its one line goes to stderr
((rc == 0)) || exit "$rc"
exec "$PY" -m pytest -rfEsx tests/test_vm_vcan_suite.py "$@"
