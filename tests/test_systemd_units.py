"""The systemd units and systemd-networkd files in systemd/: required directives, `systemd-analyze verify`
(strict: any warning fails), the offline security exposure, the ExecStart lines against the real command-line
parsers, and the networkd keys against the networkd binary's own key table.

`systemd-analyze verify` checks that every Exec*= binary exists, so it runs against a temporary root
holding copies of the units (unchanged), the host's own systemd unit directory, the host's /bin/kill and
stub executables at the documented install paths (/opt/torquecomp/venv/bin/...): what is verified is the
unit as shipped, in the layout it is installed into.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
UNIT_DIR = REPO / "systemd"
INSTALL_PREFIX = "/opt/torquecomp/"

# unit file -> the names it is verified (and started) under
UNITS = {
    "torquecomp.service": ["torquecomp.service"],
    "torquecomp@.service": ["torquecomp@can0.service", "torquecomp@vcan0.service"],
    "vcan-sim.service": ["vcan-sim.service"],
}
NETWORKD_FILES = ["80-vcan0.netdev", "80-vcan0.network", "80-can0.network"]


def parse_unit(path: Path) -> dict[str, list[tuple[str, str]]]:
    """Sections of a systemd-style INI file as lists of (key, value), repeated keys kept in order."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current: list[tuple[str, str]] | None = None
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], [])
            continue
        assert current is not None, f"{path.name}:{n}: key outside a section"
        assert "=" in line and not line.endswith("\\"), f"{path.name}:{n}: not a key=value line: {raw!r}"
        key, _, value = line.partition("=")
        current.append((key.strip(), value.strip()))
    return sections


def values(unit: dict[str, list[tuple[str, str]]], section: str, key: str) -> list[str]:
    return [v for k, v in unit.get(section, []) if k == key]


def one(unit: dict[str, list[tuple[str, str]]], section: str, key: str) -> str:
    found = values(unit, section, key)
    assert len(found) == 1, f"[{section}] {key}= set {len(found)} times: {found}"
    return found[0]


def seconds(text: str) -> float:
    units = {"ms": 0.001, "s": 1.0, "min": 60.0, "": 1.0}
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(ms|s|min|)", text)
    assert m, f"not a simple time span: {text!r}"
    return float(m.group(1)) * units[m.group(2)]


def exec_argv(value: str, instance: str) -> list[str]:
    return shlex.split(value.lstrip("-@+!:").replace("%i", instance))


@pytest.fixture(scope="module")
def torquecomp() -> dict[str, list[tuple[str, str]]]:
    return parse_unit(UNIT_DIR / "torquecomp@.service")


def test_gateway_unit_is_the_template_rendered_for_can0() -> None:
    """torquecomp.service (the name the gateway installs) cannot drift from the template."""
    import runpy

    module = runpy.run_path(str(REPO / "tools" / "render-gateway-unit.py"))
    expected = module["render"]((UNIT_DIR / "torquecomp@.service").read_text(encoding="utf-8"))
    assert (UNIT_DIR / "torquecomp.service").read_text(encoding="utf-8") == expected
    unit = parse_unit(UNIT_DIR / "torquecomp.service")
    assert one(unit, "Unit", "BindsTo") == "sys-subsystem-net-devices-can0.device"
    assert "--channel can0" in one(unit, "Service", "ExecStart")


@pytest.fixture(scope="module")
def vcan_sim() -> dict[str, list[tuple[str, str]]]:
    return parse_unit(UNIT_DIR / "vcan-sim.service")


def test_torquecomp_unit_has_the_required_directives(torquecomp: dict[str, list[tuple[str, str]]]) -> None:
    u = torquecomp
    assert one(u, "Unit", "BindsTo") == "sys-subsystem-net-devices-%i.device"
    assert "sys-subsystem-net-devices-%i.device" in one(u, "Unit", "After").split()
    s = "Service"
    assert one(u, s, "Type") == "notify"
    assert 1.0 <= seconds(one(u, s, "WatchdogSec")) <= 60.0
    assert one(u, s, "Restart") == "on-failure"
    assert one(u, s, "ExecStart").startswith(
        "/opt/torquecomp/venv/bin/torquecomp run --config /etc/torquecomp/torquecomp.toml"
    )
    assert one(u, s, "ExecReload") == "/bin/kill -HUP $MAINPID"
    assert one(u, s, "DynamicUser") == "yes"
    assert one(u, s, "StateDirectory") == "torquecomp"
    assert one(u, s, "CapabilityBoundingSet") == ""
    assert set(one(u, s, "RestrictAddressFamilies").split()) == {"AF_CAN", "AF_UNIX"}
    for key, want in {
        "ProtectSystem": "strict",
        "NoNewPrivileges": "yes",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "PrivateDevices": "yes",
        "ProtectKernelTunables": "yes",
        "ProtectKernelModules": "yes",
        "ProtectKernelLogs": "yes",
        "ProtectControlGroups": "yes",
        "MemoryDenyWriteExecute": "yes",
        "LockPersonality": "yes",
        "RestrictNamespaces": "yes",
        "SystemCallArchitectures": "native",
    }.items():
        assert one(u, s, key) == want, key
    assert "@system-service" in values(u, s, "SystemCallFilter")
    # real time for the loop's thread: no capability, the priority bounded by RLIMIT_RTPRIO at the
    # shipped configuration's, the one call it needs allowed back from @resources
    from firmware_py.config import default_config_path, load_config

    assert one(u, s, "RestrictRealtime") == "no"
    assert int(one(u, s, "LimitRTPRIO")) == load_config(default_config_path()).loop.realtime_priority > 0
    filters = values(u, s, "SystemCallFilter")
    # an allow-list first (it sets the default action), then the deny list, then the one call back
    assert filters[0] == "@system-service"
    assert filters.index("sched_setscheduler") > filters.index("~@privileged @resources")
    # the CAN interface lives in the host's network namespace
    assert values(u, s, "PrivateNetwork") in ([], ["no"])
    assert one(u, "Install", "WantedBy") == "sys-subsystem-net-devices-%i.device"
    assert one(u, "Install", "DefaultInstance") == "can0"


def test_the_key_is_a_credential_that_a_gateway_without_one_does_without(
    torquecomp: dict[str, list[tuple[str, str]]],
) -> None:
    """The FD contract's key reaches the daemon as the systemd credential its configuration reads by
    default; named by ID alone (searched in /etc/credstore/), so that its absence on a gateway of the
    classic contract skips it instead of failing the unit as LoadCredential=ID:PATH does."""
    import tomllib

    from firmware_py.secoc import CREDENTIAL_NAME, default_key_path

    assert values(torquecomp, "Service", "LoadCredential") == [CREDENTIAL_NAME]
    for key in ("LoadCredentialEncrypted", "SetCredential", "SetCredentialEncrypted"):
        assert values(torquecomp, "Service", key) == [], key
    gateway = parse_unit(UNIT_DIR / "torquecomp.service")
    assert values(gateway, "Service", "LoadCredential") == [CREDENTIAL_NAME]
    fd = tomllib.loads((REPO / "dbc" / "torquecomp_fd.toml").read_text(encoding="utf-8"))
    assert fd["contract"]["auth"]["key_file"] == ""  # empty: the credential
    path = default_key_path({"CREDENTIALS_DIRECTORY": "/run/credentials/torquecomp@can0.service"})
    assert path is not None and path.name == CREDENTIAL_NAME


def fd_drop_in() -> str:
    """The drop-in for the CAN FD contract that vcan-sim.service's header gives (its indented lines
    after "the drop-in")."""
    lines = (UNIT_DIR / "vcan-sim.service").read_text(encoding="utf-8").splitlines()
    start = next(n for n, line in enumerate(lines) if line.startswith("#") and "the drop-in" in line) + 1
    body = []
    for line in lines[start:]:
        if not line.startswith("#   "):
            break
        body.append(line[4:])
    return "\n".join(body) + "\n"


def test_vcan_sim_fd_drop_in_signs_with_the_credential(tmp_path: Path) -> None:
    sys.path.insert(0, str(REPO))
    from firmware_py.secoc import CREDENTIAL_NAME
    from vcan_sim.cli import build_parser as vcan_sim_parser

    path = tmp_path / "fd.conf"
    path.write_text(fd_drop_in())
    drop_in = parse_unit(path)
    assert values(drop_in, "Service", "LoadCredential") == [CREDENTIAL_NAME]
    assert values(drop_in, "Service", "ExecStart")[0] == ""  # resets the unit's line
    argv = exec_argv(values(drop_in, "Service", "ExecStart")[1], "")
    args = vcan_sim_parser().parse_args(argv[1:])
    assert (args.interface, args.channel) == ("socketcan", "vcan0")
    assert args.key == "${CREDENTIALS_DIRECTORY}/" + CREDENTIAL_NAME
    assert Path(args.dbc).parent == Path("/etc/torquecomp")
    assert (REPO / "dbc" / Path(args.dbc).name).is_file()  # the shipped FD contract's file name
    # the shipped unit plays the classic contract and loads no key
    assert values(parse_unit(UNIT_DIR / "vcan-sim.service"), "Service", "LoadCredential") == []


def test_vcan_sim_fd_drop_in_verifies_clean(tmp_path: Path) -> None:
    analyze = _systemd_analyze()
    units = {**_shipped_units(), "vcan-sim.service.d/fd.conf": fd_drop_in()}
    root = make_root(tmp_path / "root", units)
    p = _verify(analyze, root, "vcan-sim.service")
    assert p.returncode == 0 and p.stdout + p.stderr == "", p.stdout + p.stderr


def test_vcan_sim_unit_is_bound_to_vcan0_and_sandboxed(vcan_sim: dict[str, list[tuple[str, str]]]) -> None:
    u = vcan_sim
    assert one(u, "Unit", "BindsTo") == "sys-subsystem-net-devices-vcan0.device"
    assert "sys-subsystem-net-devices-vcan0.device" in one(u, "Unit", "After").split()
    assert one(u, "Service", "DynamicUser") == "yes"
    assert one(u, "Service", "CapabilityBoundingSet") == ""
    assert set(one(u, "Service", "RestrictAddressFamilies").split()) == {"AF_CAN", "AF_UNIX"}
    assert one(u, "Service", "ProtectSystem") == "strict"


def test_exec_start_lines_parse_with_the_real_command_line_parsers(
    torquecomp: dict[str, list[tuple[str, str]]], vcan_sim: dict[str, list[tuple[str, str]]]
) -> None:
    sys.path.insert(0, str(REPO))
    from firmware_py.cli import build_parser as torquecomp_parser
    from vcan_sim.cli import build_parser as vcan_sim_parser

    argv = exec_argv(one(torquecomp, "Service", "ExecStart"), "can0")
    assert argv[0] == "/opt/torquecomp/venv/bin/torquecomp"
    args = torquecomp_parser().parse_args(argv[1:])
    assert args.command == "run"
    assert str(args.config) == "/etc/torquecomp/torquecomp.toml"
    assert args.channel == "can0"  # the instance name picks the interface

    argv = exec_argv(one(vcan_sim, "Service", "ExecStart"), "")
    assert argv[0] == "/opt/torquecomp/venv/bin/vcan-sim"
    args = vcan_sim_parser().parse_args(argv[1:])
    assert (args.interface, args.channel) == ("socketcan", "vcan0")


def test_networkd_files_create_vcan0_and_configure_can0() -> None:
    netdev = parse_unit(UNIT_DIR / "80-vcan0.netdev")
    assert (one(netdev, "NetDev", "Name"), one(netdev, "NetDev", "Kind")) == ("vcan0", "vcan")
    vcan = parse_unit(UNIT_DIR / "80-vcan0.network")
    assert one(vcan, "Match", "Name") == "vcan0"
    can0 = parse_unit(UNIT_DIR / "80-can0.network")
    assert one(can0, "Match", "Name") == "can0"
    assert one(can0, "CAN", "BitRate") == "500000"
    assert seconds(one(can0, "CAN", "RestartSec")) == pytest.approx(0.1)


def test_networkd_keys_are_known_to_systemd_networkd() -> None:
    binary = next(
        (
            p
            for p in (Path("/lib/systemd/systemd-networkd"), Path("/usr/lib/systemd/systemd-networkd"))
            if p.exists()
        ),
        None,
    )
    if binary is None:
        pytest.skip("systemd-networkd not installed (Debian package systemd): cannot check the keys")
    table = set(re.findall(rb"\b([A-Z][A-Za-z]+\.[A-Z][A-Za-z]+)\b", binary.read_bytes()))
    assert b"CAN.BitRate" in table and b"NetDev.Kind" in table, "the key table was not found in the binary"
    for name in NETWORKD_FILES:
        for section, pairs in parse_unit(UNIT_DIR / name).items():
            for key, _ in pairs:
                assert f"{section}.{key}".encode() in table, f"{name}: [{section}] {key}= unknown to {binary}"


# ---------------------------------------------------------------- systemd-analyze


def _systemd_analyze() -> str:
    path = shutil.which("systemd-analyze")
    if path is None:
        pytest.skip("systemd-analyze not found (Debian package systemd)")
    return path


def _host_unit_dir() -> Path:
    for d in (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")):
        if (d / "sysinit.target").exists():
            return d
    pytest.skip("no systemd unit directory with sysinit.target on this host")


def make_root(root: Path, units: dict[str, str]) -> Path:
    """A root for `systemd-analyze --root`: the host's unit dir, the given units, their Exec*= binaries."""
    shutil.copytree(_host_unit_dir(), root / "usr/lib/systemd/system", symlinks=True)
    etc = root / "etc/systemd/system"
    etc.mkdir(parents=True)
    for name, text in units.items():
        (etc / name).parent.mkdir(parents=True, exist_ok=True)  # a drop-in: UNIT.d/NAME.conf
        (etc / name).write_text(text)
        for section in parse_unit(etc / name).values():
            for key, value in section:
                if not key.startswith("Exec") or not value:
                    continue
                binary = exec_argv(value, "x")[0]
                target = root / binary.lstrip("/")
                target.parent.mkdir(parents=True, exist_ok=True)
                if binary.startswith(INSTALL_PREFIX):
                    target.write_text("#!/bin/sh\nexit 0\n")  # stands for the installed venv's entry point
                    target.chmod(0o755)
                else:
                    real = Path(binary).resolve()
                    assert real.is_file(), f"{name}: {key}= binary {binary} missing on this host"
                    shutil.copy2(real, target)
    return root


def _verify(analyze: str, root: Path, name: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [analyze, "verify", "--man=no", f"--root={root}", name],
        capture_output=True,
        text=True,
        timeout=120,
    )


def _shipped_units() -> dict[str, str]:
    return {name: (UNIT_DIR / name).read_text() for name in UNITS}


@pytest.mark.parametrize("name", [n for names in UNITS.values() for n in names])
def test_systemd_analyze_verify_is_clean(tmp_path: Path, name: str) -> None:
    analyze = _systemd_analyze()
    root = make_root(tmp_path / "root", _shipped_units())
    p = _verify(analyze, root, name)
    assert p.returncode == 0 and p.stdout + p.stderr == "", p.stdout + p.stderr


def test_systemd_analyze_verify_catches_a_broken_unit(tmp_path: Path) -> None:
    """The check above can fail: a misspelt key and a bad value are reported in the same setup."""
    analyze = _systemd_analyze()
    units = _shipped_units()
    units["torquecomp@.service"] = (
        units["torquecomp@.service"]
        .replace("WatchdogSec=", "WatchdogSek=")
        .replace("RestrictAddressFamilies=AF_CAN AF_UNIX", "RestrictAddressFamilies=AF_CAN AF_BOGUS")
    )
    root = make_root(tmp_path / "root", units)
    out = _verify(analyze, root, "torquecomp@can0.service")
    assert "WatchdogSek" in out.stderr and "AF_BOGUS" in out.stderr, out.stderr


def test_systemd_analyze_verify_catches_a_missing_binary(tmp_path: Path) -> None:
    analyze = _systemd_analyze()
    root = make_root(tmp_path / "root", _shipped_units())
    (root / "opt/torquecomp/venv/bin/torquecomp").unlink()
    out = _verify(analyze, root, "torquecomp@can0.service")
    assert out.returncode != 0 and "/opt/torquecomp/venv/bin/torquecomp" in out.stderr, out.stderr


@pytest.mark.parametrize("name", ["torquecomp@can0.service", "vcan-sim.service"])
def test_security_exposure_is_low(tmp_path: Path, name: str) -> None:
    analyze = _systemd_analyze()
    root = make_root(tmp_path / "root", _shipped_units())
    p = subprocess.run(
        [analyze, "security", "--offline=yes", f"--root={root}", "--no-pager", name],
        capture_output=True,
        text=True,
        timeout=120,
    )
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", p.stdout + p.stderr)
    if m is None and "offline" in p.stderr and "nrecognized" in p.stderr:
        pytest.skip(f"this systemd-analyze has no offline security review: {p.stderr.strip()}")
    assert m, p.stdout + p.stderr
    # 1.0 as shipped (0 best, 10 worst; "OK" up to 2.9); PrivateNetwork= must stay off for can0
    assert float(m.group(1)) <= 2.0, p.stdout


# ---------------------------------------------------------------- MemoryDenyWriteExecute=yes and CPython

PR_SET_MDWE = 65  # Linux 6.3+: the kernel's own form of what MemoryDenyWriteExecute= enforces with seccomp
PR_MDWE_REFUSE_EXEC_GAIN = 1

MDWE_PROBE = f"""
import ctypes, mmap, os, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl({PR_SET_MDWE}, {PR_MDWE_REFUSE_EXEC_GAIN}, 0, 0, 0) != 0:
    print("no PR_SET_MDWE:", os.strerror(ctypes.get_errno()))
    sys.exit(77)
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
except PermissionError:
    pass
else:
    sys.exit("W+X mapping allowed: MDWE not in force")
import can, can.interfaces.socketcan, cantools, numpy
import firmware_py.daemon, vcan_sim.cli
db = cantools.database.load_file(sys.argv[1])
msg = db.messages[0]
data = msg.encode({{s.name: 0 for s in msg.signals}}, strict=False)
with can.Bus(interface="virtual", channel="mdwe") as a, can.Bus(interface="virtual", channel="mdwe") as b:
    a.send(can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False))
    got = b.recv(timeout=2)
    assert got is not None and bytes(got.data) == data
print("ok", float(numpy.linalg.norm(numpy.arange(4.0))))
"""


def test_cpython_and_the_daemon_stack_run_with_write_xor_execute_memory() -> None:
    p = subprocess.run(
        [sys.executable, "-c", MDWE_PROBE, str(REPO / "dbc/torquecomp_p2.dbc")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    if p.returncode == 77:
        pytest.skip(f"kernel cannot enforce W^X per process: {p.stdout.strip()}")
    assert p.returncode == 0 and p.stdout.startswith("ok "), p.stdout + p.stderr
