#!/bin/sh
# /init of the vcan-vm initramfs (stage 1). Runs under busybox as PID 1 in the guest.
# Built into the initramfs by vcan-vm.sh; changing this file changes the initramfs cache key.
#
# 1. load the kernel modules listed in /etc/modules.order (dependency order, from modinfo)
# 2. mount the writable 9p export "vmout" (job description + results) and the host root "hostroot"
#    (read-only; a tmpfs overlay on top makes it look writable, writes are lost at power-off)
# 3. mount proc, sys, dev, dev/pts, dev/shm, tmp, run inside it and bind the export at its host path
# 4. chroot into it and run the host's tools/vm/guest-stage2.sh, which runs the command
#    (INIT=systemd in job.conf: exec the host's systemd as PID 1 in it instead, whose only job is a
#    oneshot unit running stage 2 on the console and then powering off)
# 5. power off (QEMU runs with -no-reboot; panic=-1 turns a dying init into an exit too)
set -u
PATH=/bin
export PATH

msg() { echo "vcan-vm[guest]: $*"; }
trace() { # kernel command line "tqvm_trace=1" (TORQUECOMP_VM_KAPPEND) prints the boot steps with the guest uptime
    [ "${tqvm_trace:-0}" = 1 ] || return 0
    read -r up _ </proc/uptime
    msg "[$up] $*"
}
die() {
    msg "FATAL: $*"
    sync
    poweroff -f
    sleep 5
    exit 1
}

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1
# Keep kernel messages off the console so that it carries the command's output only;
# plain LF line ends (no CR) on the serial line.
dmesg -n 1
stty -F /dev/console -onlcr 2>/dev/null || true
trace "init started"

while read -r mod; do
    [ -n "$mod" ] || continue
    insmod "/lib/modules/$mod.ko" || die "insmod $mod failed"
    trace "insmod $mod"
done </etc/modules.order
trace "modules loaded"

mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 vmout /out || die "cannot mount the 9p export vmout"
[ -r /out/job.conf ] || die "no job.conf in the export"
# shellcheck source=/dev/null
. /out/job.conf
# job.conf sets: OUT_PATH (host path of the export), STAGE2 (host path of guest-stage2.sh), OVERLAY (1|0),
# INIT (stage2|systemd)

mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,ro,cache=loose hostroot /lower \
    || die "cannot mount the 9p host root"

root=/lower
if [ "$OVERLAY" = 1 ]; then
    mount -t tmpfs -o mode=0755 tmpfs /rw || die "tmpfs for the overlay"
    mkdir -p /rw/upper /rw/work
    if mount -t overlay overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work /newroot; then
        root=/newroot
    else
        msg "overlay over the host root failed; the host root stays read-only"
    fi
fi

mount -t proc proc "$root/proc" || die "mount proc"
mount -t sysfs sysfs "$root/sys" || die "mount sysfs"
mount -t devtmpfs devtmpfs "$root/dev" || die "mount devtmpfs"
mkdir -p "$root/dev/pts" "$root/dev/shm"
mount -t devpts -o newinstance,ptmxmode=0666 devpts "$root/dev/pts" || die "mount devpts"
mount -t tmpfs -o mode=1777 tmpfs "$root/dev/shm" || die "mount /dev/shm"
# A checkout under /tmp (CI may clone there) must stay visible under the guest's own /tmp tmpfs:
# set its top directory aside, mount the tmpfs, move it back.
keep=""
case "$STAGE2" in /tmp/?*/*)
    keep=$(echo "$STAGE2" | cut -d/ -f1-3)
    mkdir -p /keep && mount -o bind "$root$keep" /keep || die "cannot keep $keep" ;;
esac
mount -t tmpfs -o mode=1777 tmpfs "$root/tmp" || die "mount /tmp"
if [ -n "$keep" ]; then
    mkdir -p "$root$keep" && mount -o move /keep "$root$keep" || die "cannot restore $keep"
fi
mount -t tmpfs -o mode=0755 tmpfs "$root/run" || die "mount /run"
mkdir -p "$root/run/lock" "$root/run/shm"
[ -d "$root/var/tmp" ] && mount -t tmpfs -o mode=1777 tmpfs "$root/var/tmp"
mkdir -p "$root$OUT_PATH" 2>/dev/null
mount --bind /out "$root$OUT_PATH" || die "cannot bind the export at $OUT_PATH"

if [ "${INIT:-stage2}" = systemd ]; then
    [ "$root" = /newroot ] || die "INIT=systemd needs the writable overlay over the host root"
    units="$root/etc/systemd/system"
    mkdir -p "$units"
    cat >"$units/tqvm.target" <<EOF
[Unit]
Description=vcan-vm: run the job, then power off
Requires=tqvm-job.service
After=tqvm-job.service
AllowIsolate=yes
EOF
    # the job needs journald and udev (device units such as sys-subsystem-net-devices-vcan0.device),
    # not the host's multi-user.target
    cat >"$units/tqvm-job.service" <<EOF
[Unit]
Description=vcan-vm job (guest-stage2.sh)
Wants=systemd-journald.service systemd-udevd.service systemd-udev-trigger.service
After=systemd-journald.service systemd-udevd.service systemd-udev-trigger.service
DefaultDependencies=no
SuccessAction=poweroff-force
FailureAction=poweroff-force

[Service]
Type=oneshot
ExecStart=/bin/sh $STAGE2 $OUT_PATH
StandardInput=null
StandardOutput=tty
StandardError=inherit
TTYPath=/dev/console
TimeoutStartSec=infinity
EOF
    # units of the host that would wait for a terminal or a network the guest does not have
    for unit in systemd-firstboot.service systemd-timesyncd.service systemd-pstore.service \
        getty@tty1.service serial-getty@ttyS0.service; do
        ln -sf /dev/null "$units/$unit"
    done
    # a host that is itself a container marks its root so (/.dockerenv, /run/.containerenv): the guest is
    # a machine, and systemd must run udev and device units, which it skips in a container
    rm -f "$root/.dockerenv" "$root/.containerenv"
    [ -x "$root/lib/systemd/systemd" ] || die "no /lib/systemd/systemd in the host root"
    trace "mounts done, exec systemd"
    exec chroot "$root" /lib/systemd/systemd --unit=tqvm.target --show-status=false
fi

trace "mounts done, chroot"
chroot "$root" /bin/sh "$STAGE2" "$OUT_PATH"
rc=$?
[ "$rc" = 0 ] || msg "stage 2 ended with status $rc"
sync
umount "$root$OUT_PATH" 2>/dev/null
umount /out 2>/dev/null
poweroff -f
sleep 5
