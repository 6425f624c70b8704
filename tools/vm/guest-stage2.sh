#!/bin/sh
# Stage 2 of a vcan-vm guest: runs chrooted in the (shared) host root, with the host's own /bin/sh,
# ip, can-utils and Python. Argument: the host path of the writable export, which holds
#   job.env  environment (exported) and TQVM_* settings (not exported), written by vcan-vm.sh
#   job.cmd  the command line to run
# and receives
#   status   the command's exit status (written last; its absence means the run did not complete)
set -u
out=$1
msg() { echo "vcan-vm[guest]: $*"; }

# shellcheck source=/dev/null
. "$out/job.env" || { msg "FATAL: cannot read $out/job.env"; exit 1; }

ip link set lo up || { msg "FATAL: cannot bring up lo"; exit 1; }
for ifc in $TQVM_IFACES; do
    ip link add dev "$ifc" type vcan || { msg "FATAL: cannot create $ifc (type vcan)"; exit 1; }
    ip link set "$ifc" up || { msg "FATAL: cannot bring up $ifc"; exit 1; }
done
cd "$TQVM_CWD" || { msg "FATAL: no directory $TQVM_CWD in the guest"; exit 1; }

read -r up _ </proc/uptime
msg "---- begin (guest up ${up} s) ----"
# Output through a pipe, not the console tty: no colours, no pagers, as under CI.
{
    "$TQVM_SHELL" -c "$(cat "$out/job.cmd")" </dev/null
    echo "$?" >"$out/status.tmp"
} 2>&1 | cat
rc=$(cat "$out/status.tmp" 2>/dev/null) || { msg "FATAL: the command's status was not recorded"; exit 1; }
mv "$out/status.tmp" "$out/status"
read -r up _ </proc/uptime
msg "---- end (status $rc, guest up ${up} s) ----"
exit 0
