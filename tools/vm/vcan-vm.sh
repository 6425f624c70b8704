#!/usr/bin/env bash
# vcan-vm: run a command inside a small QEMU guest whose (Debian) kernel has real SocketCAN and a vcan0,
# with the host's root file system shared into it. For hosts whose own kernel has no CAN.
#
#   vcan-vm.sh setup                 install what is needed (Debian packages); exit 77 when it cannot
#   vcan-vm.sh status                exit 0 when ready, 77 (one line why) when not; installs nothing
#   vcan-vm.sh build                 build (or find in the cache) the initramfs, print its path
#   vcan-vm.sh run [OPTS] [--] CMD…  boot, create vcan0, run CMD (a shell command line) in the host's
#                                    cwd with the host's PATH, power off; exit with CMD's exit status
#   vcan-vm.sh check [IFACE] [--create]  exit 0 when THIS kernel has a usable vcan IFACE (no VM needed);
#                                    --create: create it first if missing (root, vcan module)
#   vcan-vm.sh clean                 remove the build cache
#
# run options: --timeout S (hard limit for the whole guest, default $TORQUECOMP_VM_TIMEOUT or 240)
#   --mem MB (1024)  --cpus N (1)  --out DIR (writable export, kept; default a temporary one)
#   --env K=V (repeatable)  --iface NAME (repeatable, default vcan0)  --cwd DIR  --no-overlay
#   --init systemd  the host's systemd as PID 1 of the guest (journald, udev; the command runs as a oneshot
#                   unit that powers the guest off when it ends); default: a plain shell, no service manager
#   --icount SHIFT  virtual guest clock: each instruction takes 2^SHIFT ns of guest time (0: a 1-GIPS CPU)
#                   and idle time is skipped, so real-time loops keep their schedule in guest time however
#                   slow TCG is; one CPU only. Wall time is what the instructions cost (default
#                   $TORQUECOMP_VM_ICOUNT, empty: off, the guest clock is the host's). While a process
#                   waits for the host (9p) the clock jumps from timer to timer: time limits in the guest
#                   belong on the host's clock (tools/vm/limits.py), a real-time process's files off 9p
# run exit status: CMD's own, or 77 not set up, 124 time limit hit, 125 the guest gave no status.
# Settings: TORQUECOMP_VM_BUILD (cache dir, default <repo>/build/vm), TORQUECOMP_VM_KERNEL (version),
#   TORQUECOMP_VM_ACCEL (tcg; KVM hangs on some hosts), TORQUECOMP_VM_TIMEOUT, TORQUECOMP_VM_MEM,
#   TORQUECOMP_VM_CPUS, TORQUECOMP_VM_ICOUNT, TORQUECOMP_VM_KAPPEND (kernel command line instead of
#   "quiet loglevel=1", e.g. "loglevel=7 tqvm_trace=1" shows the boot with timings).

set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
BUILD=${TORQUECOMP_VM_BUILD:-$REPO/build/vm}
EXIT_UNAVAILABLE=77
EXIT_TIMEOUT=124
EXIT_HARNESS=125

# Modules for the guest, loaded with insmod in dependency order (modinfo -F depends decides the order).
REQUIRED_MODULES=(virtio_pci 9pnet_virtio 9p can can_raw can_bcm can_dev vcan)
OPTIONAL_MODULES=(overlay can_gw vxcan)
# Host environment variables passed into the guest (plus every TORQUECOMP_* and --env K=V).
PASS_ENV=(PATH HOME USER LOGNAME LANG LC_ALL LC_CTYPE TZ VIRTUAL_ENV PYTHONPATH PYTHONHASHSEED
    PYTHONDONTWRITEBYTECODE PYTHONWARNINGS OPENBLAS_CORETYPE OPENBLAS_L2_SIZE CI)

say() { echo "vcan-vm: $*" >&2; }
die() { say "error: $*"; exit "$EXIT_HARNESS"; }
unavailable() { say "unavailable: $*"; exit "$EXIT_UNAVAILABLE"; }

sq() { # single-quote $1 for sh
    local s=${1//\'/\'\\\'\'}
    printf "'%s'" "$s"
}

ensure_build_dir() {
    mkdir -p "$BUILD"
    # keep the cache out of git without touching the repository's .gitignore
    [[ -e $BUILD/.gitignore ]] || printf '*\n' >"$BUILD/.gitignore"
}

# ---------------------------------------------------------------- discovery

static_busybox() { # print the path of a statically linked busybox
    local b
    for b in /bin/busybox /usr/bin/busybox "$(command -v busybox 2>/dev/null || true)"; do
        [[ -n $b && -x $b ]] || continue
        if ! ldd "$b" >/dev/null 2>&1; then # ldd fails on a static binary
            echo "$b"
            return 0
        fi
    done
    return 1
}

kernel_ok() { # $1 = version: readable bzImage and a vcan module (or built in)
    [[ -r /boot/vmlinuz-$1 && -e /lib/modules/$1/modules.dep ]] || return 1
    modinfo -k "$1" -F filename vcan >/dev/null 2>&1
}

find_kernel() { # sets KVER
    local v
    if [[ -n ${TORQUECOMP_VM_KERNEL:-} ]]; then
        kernel_ok "$TORQUECOMP_VM_KERNEL" || return 1
        KVER=$TORQUECOMP_VM_KERNEL
        return 0
    fi
    [[ -d /lib/modules ]] || return 1
    command -v modinfo >/dev/null 2>&1 || return 1
    while read -r v; do
        if [[ -n $v ]] && kernel_ok "$v"; then
            KVER=$v
            return 0
        fi
    done < <(find /lib/modules -mindepth 1 -maxdepth 1 -printf '%f\n' | sort -rV)
    return 1
}

missing_packages() { # print the Debian packages still needed, one per line
    command -v qemu-system-x86_64 >/dev/null 2>&1 || echo qemu-system-x86
    static_busybox >/dev/null || echo busybox-static
    { command -v cansend && command -v candump; } >/dev/null 2>&1 || echo can-utils
    command -v modinfo >/dev/null 2>&1 || echo kmod
    command -v cpio >/dev/null 2>&1 || echo cpio
    command -v ip >/dev/null 2>&1 || echo iproute2
    command -v timeout >/dev/null 2>&1 || echo coreutils
    # --init systemd: the host's systemd as the guest's PID 1, with udev for device units
    [[ -x /lib/systemd/systemd ]] || echo systemd
    [[ -x /lib/systemd/systemd-udevd ]] || echo udev
    if ! find_kernel; then
        echo linux-image-amd64
        # linux-image-* needs an initramfs generator; the smallest one, unless one is already there
        # (never replace a host's initramfs-tools or dracut)
        if ! dpkg-query -W -f='${Status}\n' initramfs-tools dracut tiny-initramfs 2>/dev/null \
            | grep -q ' installed$'; then
            echo tiny-initramfs
        fi
    fi
}

cmd_status() {
    local missing
    missing=$(missing_packages | tr '\n' ' ')
    [[ -z $missing ]] || unavailable "not set up, missing Debian packages: ${missing% } (run: $0 setup)"
    find_kernel || unavailable "no kernel with a vcan module under /boot + /lib/modules"
    echo "vcan-vm: ready (kernel $KVER, $(qemu-system-x86_64 --version | head -n1))"
}

cmd_setup() {
    local missing log rc
    mapfile -t missing < <(missing_packages)
    if ((${#missing[@]} == 0)); then
        cmd_status
        return 0
    fi
    [[ $(id -u) == 0 ]] || unavailable "not root, cannot install Debian packages: ${missing[*]}"
    command -v apt-get >/dev/null 2>&1 || unavailable "no apt-get on this host, cannot install: ${missing[*]}"
    ensure_build_dir
    log=$BUILD/setup.log
    say "installing ${missing[*]} (log: $log)"
    local apt_opts=(-q -o Acquire::Retries=1 -o Acquire::http::Timeout=30 -o Acquire::https::Timeout=30)
    rc=0
    timeout 300 apt-get "${apt_opts[@]}" update >"$log" 2>&1 || rc=$?
    ((rc == 0)) || unavailable "apt-get update failed (status $rc; no network/registry?): $(grep -E '^(E|W):' "$log" | tail -n1)"
    rc=0
    DEBIAN_FRONTEND=noninteractive timeout 900 apt-get "${apt_opts[@]}" install -y --no-install-recommends \
        "${missing[@]}" >>"$log" 2>&1 || rc=$?
    ((rc == 0)) || unavailable "apt-get install failed (status $rc): $(grep -E '^E:' "$log" | tail -n1)"
    mapfile -t missing < <(missing_packages)
    ((${#missing[@]} == 0)) || unavailable "still missing after install: ${missing[*]}"
    cmd_status
}

# ---------------------------------------------------------------- initramfs

resolve_modules() { # print "name path" lines in load order; $@ = module names
    local -A seen=()
    _add() {
        local m=${1//-/_} f deps d
        [[ -n ${seen[$m]:-} ]] && return 0
        seen[$m]=1
        f=$(modinfo -k "$KVER" -F filename "$m" 2>/dev/null) || return 1
        deps=$(modinfo -k "$KVER" -F depends "$m" 2>/dev/null || true)
        for d in ${deps//,/ }; do
            _add "$d" || return 1
        done
        [[ $f == "(builtin)" || $f == "" ]] || echo "$m $f"
    }
    local m
    for m in "${REQUIRED_MODULES[@]}"; do
        _add "$m" || die "kernel $KVER has no module $m"
    done
    for m in "${OPTIONAL_MODULES[@]}"; do
        _add "$m" || say "kernel $KVER has no module $m (optional, skipped)"
    done
}

cmd_build() { # sets INITRD
    local bb key tmp m f out
    find_kernel || unavailable "no kernel with a vcan module (run: $0 setup)"
    bb=$(static_busybox) || unavailable "no static busybox (run: $0 setup)"
    command -v cpio >/dev/null 2>&1 || unavailable "no cpio (run: $0 setup)"
    ensure_build_dir
    key=$( {
        echo "$KVER ${REQUIRED_MODULES[*]} / ${OPTIONAL_MODULES[*]}"
        stat -c '%s %Y' "/lib/modules/$KVER/modules.dep" "$bb"
        cat "$HERE/guest-init.sh"
    } | sha256sum | cut -c1-12)
    INITRD=$BUILD/initramfs-$KVER-$key.cpio
    if [[ -s $INITRD ]]; then
        echo "$INITRD"
        return 0
    fi
    tmp=$(mktemp -d "$BUILD/initramfs.XXXXXX")
    mkdir -p "$tmp"/{bin,dev,proc,sys,etc,lib/modules,out,lower,newroot,rw}
    cp "$bb" "$tmp/bin/busybox"
    for m in sh mount umount mkdir insmod chroot poweroff sync cat echo sleep dmesg stty; do
        ln -s busybox "$tmp/bin/$m"
    done
    : >"$tmp/etc/modules.order"
    while read -r m f; do
        case $f in
            *.ko) cp "$f" "$tmp/lib/modules/$m.ko" ;;
            *.ko.xz) xz -dc "$f" >"$tmp/lib/modules/$m.ko" ;;
            *.ko.zst) zstd -qdc "$f" >"$tmp/lib/modules/$m.ko" ;;
            *.ko.gz) gzip -dc "$f" >"$tmp/lib/modules/$m.ko" ;;
            *) die "unexpected module file $f" ;;
        esac
        echo "$m" >>"$tmp/etc/modules.order"
    done < <(resolve_modules)
    install -m 0755 "$HERE/guest-init.sh" "$tmp/init"
    out=$(mktemp "$BUILD/initramfs.cpio.XXXXXX")
    (cd "$tmp" && find . -mindepth 1 | LC_ALL=C sort | cpio -o -H newc -R 0:0 --quiet) >"$out"
    mv -f "$out" "$INITRD" # atomic: concurrent builds give the same file
    chmod 0644 "$INITRD"
    rm -rf "$tmp"
    local f2
    for f2 in "$BUILD/initramfs-$KVER-"*.cpio; do # drop stale cache entries of this kernel
        [[ $f2 == "$INITRD" ]] || rm -f "$f2"
    done
    say "built $INITRD ($(du -k "$INITRD" | cut -f1) KiB)"
    echo "$INITRD"
}

find_boot_image() { # sets BOOT_IMAGE: the uncompressed vmlinux (PVH boot, skips the decompressor:
    # about 7 s less under TCG), cached; the bzImage when it cannot be extracted
    BOOT_IMAGE=$BUILD/vmlinux-$KVER
    [[ -s $BOOT_IMAGE && $BOOT_IMAGE -nt /boot/vmlinuz-$KVER ]] && return 0
    if ! grep -q '^CONFIG_PVH=y' "/boot/config-$KVER" 2>/dev/null || ! command -v python3 >/dev/null 2>&1; then
        BOOT_IMAGE=/boot/vmlinuz-$KVER
        return 0
    fi
    local tmp
    tmp=$(mktemp "$BUILD/vmlinux.XXXXXX")
    if python3 - "/boot/vmlinuz-$KVER" "$tmp" <<'PY'; then
import lzma, sys
data = open(sys.argv[1], "rb").read()
start = data.find(b"\xfd7zXZ\x00")
if start < 0:
    sys.exit(1)
elf = lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(data[start:])
if elf[:4] != b"\x7fELF":
    sys.exit(1)
open(sys.argv[2], "wb").write(elf)
PY
        chmod 0644 "$tmp"
        mv -f "$tmp" "$BOOT_IMAGE"
    else
        rm -f "$tmp"
        say "cannot extract vmlinux from /boot/vmlinuz-$KVER (not xz?); booting the bzImage (slower)"
        BOOT_IMAGE=/boot/vmlinuz-$KVER
    fi
}

# ---------------------------------------------------------------- run

QEMU_PID=
OUT=
OUT_IS_TEMP=0
cleanup() {
    if [[ -n $QEMU_PID ]] && kill -0 "$QEMU_PID" 2>/dev/null; then
        kill -TERM "$QEMU_PID" 2>/dev/null || true # timeout(1) passes it on to qemu
        sleep 1
        kill -KILL "$QEMU_PID" 2>/dev/null || true
        pkill -KILL -P "$QEMU_PID" 2>/dev/null || true
    fi
    if ((OUT_IS_TEMP)) && [[ -n $OUT ]]; then
        rm -rf "$OUT"
    fi
}

cmd_run() {
    local timeout_s=${TORQUECOMP_VM_TIMEOUT:-240} mem=${TORQUECOMP_VM_MEM:-1024} cpus=${TORQUECOMP_VM_CPUS:-1}
    local accel=${TORQUECOMP_VM_ACCEL:-tcg} cwd=$PWD overlay=1 out_arg="" icount=${TORQUECOMP_VM_ICOUNT:-}
    local init=stage2
    local -a extra_env=() ifaces=()
    while (($#)); do
        case $1 in
            --timeout) timeout_s=$2; shift 2 ;;
            --mem) mem=$2; shift 2 ;;
            --cpus) cpus=$2; shift 2 ;;
            --out) out_arg=$2; shift 2 ;;
            --env) [[ $2 == *=* ]] || die "--env wants K=V, got '$2'"; extra_env+=("$2"); shift 2 ;;
            --iface) ifaces+=("$2"); shift 2 ;;
            --cwd) cwd=$2; shift 2 ;;
            --no-overlay) overlay=0; shift ;;
            --icount) icount=$2; shift 2 ;;
            --init) init=$2; shift 2 ;;
            --) shift; break ;;
            -*) die "unknown run option $1" ;;
            *) break ;;
        esac
    done
    (($#)) || die "run: no command given"
    ((${#ifaces[@]})) || ifaces=(vcan0)
    local cmdline="$*"
    [[ $timeout_s =~ ^[0-9]+([.][0-9]+)?$ ]] || die "--timeout wants seconds, got '$timeout_s'"
    [[ $init == stage2 || $init == systemd ]] || die "--init wants stage2 or systemd, got '$init'"
    if [[ $init == systemd ]]; then
        ((overlay)) || die "--init systemd needs the overlay (not --no-overlay)"
        [[ -x /lib/systemd/systemd ]] || unavailable "no /lib/systemd/systemd on this host (Debian package systemd)"
    fi
    if [[ -n $icount ]]; then
        [[ $icount =~ ^[0-9]$ ]] || die "--icount wants a shift 0..9, got '$icount'"
        [[ $accel == tcg ]] || die "--icount needs accel tcg, not $accel"
        ((cpus == 1)) || die "--icount runs one CPU only (got --cpus $cpus)"
    fi

    local missing
    missing=$(missing_packages | tr '\n' ' ')
    [[ -z $missing ]] || unavailable "not set up, missing Debian packages: ${missing% } (run: $0 setup)"
    cmd_build >/dev/null
    find_boot_image
    cwd=$(cd "$cwd" && pwd -P) || die "no directory $cwd"

    trap cleanup EXIT
    trap 'say "interrupted"; exit 130' INT
    trap 'say "terminated"; exit 143' TERM
    if [[ -n $out_arg ]]; then
        mkdir -p "$out_arg"
        OUT=$(cd "$out_arg" && pwd -P)
    else
        ensure_build_dir
        mkdir -p "$BUILD/runs"
        OUT=$(mktemp -d "$BUILD/runs/run.XXXXXX")
        OUT_IS_TEMP=1
    fi
    [[ $OUT != *,* ]] || die "the export directory must not contain a comma (qemu option syntax): $OUT"
    rm -f "$OUT/status" "$OUT/status.tmp"

    # job description for the guest
    {
        echo "OUT_PATH=$(sq "$OUT")"
        echo "STAGE2=$(sq "$HERE/guest-stage2.sh")"
        echo "OVERLAY=$overlay"
        echo "INIT=$init"
    } >"$OUT/job.conf"
    local var shell=/bin/sh
    [[ -x /bin/bash ]] && shell=/bin/bash
    {
        for var in "${PASS_ENV[@]}"; do
            [[ -n ${!var+x} ]] && echo "export $var=$(sq "${!var}")"
        done
        while IFS='=' read -r var _; do
            [[ $var == TORQUECOMP_* ]] && echo "export $var=$(sq "${!var}")"
        done < <(env)
        echo "export PYTHONUNBUFFERED=1 TERM=dumb"
        echo "export TORQUECOMP_VM=1"
        echo "export TORQUECOMP_VM_OUT=$(sq "$OUT")"
        echo "export TORQUECOMP_VCAN=$(sq "${ifaces[0]}")"
        for var in "${extra_env[@]}"; do
            echo "export ${var%%=*}=$(sq "${var#*=}")"
        done
        echo "TQVM_CWD=$(sq "$cwd")"
        echo "TQVM_IFACES=$(sq "${ifaces[*]}")"
        echo "TQVM_SHELL=$(sq "$shell")"
    } >"$OUT/job.env"
    printf '%s\n' "$cmdline" >"$OUT/job.cmd"

    local -a qemu=(qemu-system-x86_64
        -machine "pc,accel=$accel" -cpu max -smp "$cpus" -m "$mem"
        -nodefaults -no-user-config -display none -serial stdio -no-reboot
        -kernel "$BOOT_IMAGE" -initrd "$INITRD"
        -append "console=ttyS0 panic=-1 ${TORQUECOMP_VM_KAPPEND:-quiet loglevel=1} i8042.noaux i8042.nokbd i8042.nopnp mitigations=off"
        -virtfs "local,path=/,mount_tag=hostroot,security_model=none,readonly=on,multidevs=remap"
        -virtfs "local,path=$OUT,mount_tag=vmout,security_model=none,multidevs=remap")
    if [[ -n $icount ]]; then
        # the guest's clock counts executed instructions (2^shift ns each) and jumps over idle time:
        # the guest is a machine of fixed speed whatever the host's load, and never lags in its own time
        # (but a wait for the host, a 9p request, is idle time too: the clock jumps through it)
        qemu+=(-icount "shift=$icount,sleep=off")
    fi
    local t0 t1 rc=0
    t0=$(date +%s.%N)
    timeout -k 5 "$timeout_s" "${qemu[@]}" </dev/null &
    QEMU_PID=$!
    wait "$QEMU_PID" || rc=$?
    QEMU_PID=
    t1=$(date +%s.%N)
    local elapsed
    elapsed=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }')
    if [[ -s $OUT/status ]]; then
        local status
        status=$(<"$OUT/status")
        [[ $status =~ ^[0-9]+$ ]] || die "bad status file content '$status'"
        say "status $status, boot+run+poweroff ${elapsed} s (kernel $KVER, accel $accel${icount:+, icount shift $icount})"
        return "$status"
    fi
    if ((rc == 124 || rc == 137)); then
        say "error: time limit of ${timeout_s} s hit, guest stopped (no exit status)"
        return "$EXIT_TIMEOUT"
    fi
    say "error: the guest gave no exit status (qemu status $rc after ${elapsed} s; see console output above)"
    return "$EXIT_HARNESS"
}

cmd_check() {
    command -v python3 >/dev/null 2>&1 || { say "no python3 for the AF_CAN check"; exit 1; }
    exec python3 "$HERE/harness.py" check-host "$@"
}

main() {
    local sub=${1:-}
    (($#)) && shift
    case $sub in
        setup) cmd_setup ;;
        status) cmd_status ;;
        build) cmd_build ;;
        run)
            local rc=0
            cmd_run "$@" || rc=$?
            exit "$rc"
            ;;
        check) cmd_check "$@" ;;
        clean) rm -rf "$BUILD" ;;
        -h | --help | help) sed -n '2,/^$/p' "$0" | sed -e '/^$/d' -e 's/^# \{0,1\}//' ;;
        *) say "usage: $0 setup|status|build|run [OPTS] [--] CMD...|check [IFACE]|clean"; exit 2 ;;
    esac
}

main "$@"
