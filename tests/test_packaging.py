"""A real (non-editable) install, as `make install` does it on a gateway: every module of the source
tree is installed and the installed commands run. The development venv's editable install would
hide a package missing from pyproject.toml."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: source folder -> installed package (pyproject.toml's package-dir)
PACKAGE_ROOTS = {
    "firmware_py": "firmware_py",
    "vcan_sim": "vcan_sim",
    "torquecomp_tools": "torquecomp_tools",
    "torquecomp_fleet": "torquecomp_fleet",
    "dbc": "torquecomp_contract",
}


def _tracked_files() -> list[str]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout: the installed files are compared with the tracked ones")
    return out.stdout.splitlines()


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The tracked tree copied out and installed with pip into a target folder (no dependencies)."""
    tmp = tmp_path_factory.mktemp("pkg")
    src = tmp / "src"
    for name in _tracked_files():
        dest = src / name
        dest.parent.mkdir(parents=True, exist_ok=True)
        if os.path.islink(ROOT / name):
            dest.symlink_to(os.readlink(ROOT / name))
        else:
            shutil.copy2(ROOT / name, dest)
    target = tmp / "target"
    result = subprocess.run(
        [
            *(sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"),
            *("--no-deps", "--no-build-isolation", "--target", str(target), str(src)),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    return target


def test_every_module_and_data_file_is_installed(installed: Path) -> None:
    tracked = _tracked_files()
    missing = []
    for name in tracked:
        top, _, rest = name.partition("/")
        if top not in PACKAGE_ROOTS or not rest:
            continue
        # the VM harness's shell scripts and the venv script run from a checkout only
        if name.endswith((".py", ".dbc", ".toml", ".csv", "py.typed")) and not (
            (installed / PACKAGE_ROOTS[top] / rest).exists()
        ):
            missing.append(name)
    assert missing == [], f"not installed: {missing}"


def test_the_installed_commands_run(installed: Path, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(installed)}
    for module in ("firmware_py.cli", "vcan_sim.cli"):
        result = subprocess.run(
            [sys.executable, "-m", module, "--help"], cwd=tmp_path, env=env, capture_output=True, text=True
        )
        assert result.returncode == 0, result.stderr
    # the commands import their subpackages on use: a replay and a bench's help reach them
    sim = subprocess.run(
        [sys.executable, "-m", "vcan_sim.cli", "--scenario", "paper", "--duration", "3", "--log", "p.log"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert sim.returncode == 0, sim.stderr
    for args in (["replay", "p.log", "--json"], ["bench", "hil", "--help"], ["dbc", "check"]):
        result = subprocess.run(
            [sys.executable, "-m", "firmware_py.cli", *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
        )
        assert result.returncode == 0, (args, result.stderr)
    # and they ran the installed copy, not the checkout
    where = subprocess.run(
        [
            sys.executable,
            "-c",
            "import firmware_py, torquecomp_tools.bench as b; print(firmware_py.__file__, b.__file__)",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert all(Path(p).is_relative_to(installed) for p in where.stdout.split()), where.stdout


def test_only_project_scoped_packages_are_installed(installed: Path) -> None:
    """No generic top-level name (such as `tools`) lands in site-packages, nor the QEMU harness."""
    top = {p.name for p in installed.iterdir() if not p.name.endswith(".dist-info") and p.name != "bin"}
    assert top == set(PACKAGE_ROOTS.values())
    assert not list(installed.rglob("vcan-vm.sh")) and not list(installed.rglob("harness.py"))


def test_the_installed_plugins_are_found_through_their_entry_points(installed: Path, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(installed)}
    code = "from firmware_py import cli\nprint(' '.join(f'{p.name}={p.target}' for p in cli.plugins()))\n"
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, check=True
    )
    assert result.stdout.split() == [
        "bench=torquecomp_tools.bench:add_parser",
        "fleet=torquecomp_fleet.cli:add_parser",
        "plot=torquecomp_tools.plot:add_parser",
    ]
