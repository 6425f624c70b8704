"""The package boundaries: what the gateway imports, no import circles, plug-in subcommands.

docs/architecture.md draws the boundaries these tests hold: firmware_py imports no other
package of the project; vcan_sim and torquecomp_fleet may import firmware_py; torquecomp_tools may
import all three; nothing imports torquecomp_tools or torquecomp_fleet except through the
`torquecomp.commands` entry points.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from firmware_py import cli
from firmware_py.errors import CommandUnavailable
from tests.test_packaging import PACKAGE_ROOTS

ROOT = Path(__file__).resolve().parent.parent
#: the product's packages: source folder -> import name (the installed ones, and the VM harness)
PACKAGES = {**PACKAGE_ROOTS, "tools/vm": "tools.vm"}
#: which product packages each may import (the layering of docs/architecture.md)
MAY_IMPORT = {
    "firmware_py": {"firmware_py", "torquecomp_contract"},
    "torquecomp_contract": {"torquecomp_contract"},
    "vcan_sim": {"vcan_sim", "firmware_py", "torquecomp_contract"},
    "torquecomp_tools": {
        "torquecomp_tools",
        "torquecomp_fleet",
        "vcan_sim",
        "firmware_py",
        "torquecomp_contract",
    },
    "torquecomp_fleet": {"torquecomp_fleet", "firmware_py", "torquecomp_contract"},
    "tools.vm": {"tools.vm", "vcan_sim", "firmware_py", "torquecomp_contract"},
}


# -- what `torquecomp run --help` imports ---------------------------------------------------------


def _dist_closure(names: set[str], extra: str = "") -> set[str]:
    """The installed distributions `names` need, transitively (`extra` chosen at the first level)."""
    seen: set[str] = set()
    todo = [(n, extra) for n in names]
    while todo:
        name, wanted = todo.pop()
        key = name.lower().replace("-", "_")
        if key in seen:
            continue
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue
        seen.add(key)
        for line in requires:
            req = Requirement(line)
            if req.marker is None or req.marker.evaluate({"extra": wanted}):
                todo.append((req.name, ""))
    return seen


def _top_level_modules(dists: set[str]) -> set[str]:
    """The top-level import names that the distributions `dists` install."""
    tops = set()
    for top, owners in metadata.packages_distributions().items():
        if any(o.lower().replace("-", "_") in dists for o in owners):
            tops.add(top)
    return tops


def _imported(args: list[str]) -> set[str]:
    """Modules `python -X importtime ARGS` imports, without those of a bare interpreter start."""

    def names(cmd: list[str]) -> set[str]:
        proc = subprocess.run(
            [sys.executable, "-X", "importtime", *cmd], capture_output=True, text=True, cwd=ROOT
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        return {
            line.split("|")[2].strip()
            for line in proc.stderr.splitlines()
            if line.startswith("import time:") and line.count("|") == 2 and "cumulative" not in line
        }

    return names(args) - names(["-c", "pass"])


def test_the_gateway_command_imports_only_firmware() -> None:
    """`python -X importtime $(which torquecomp) run --help`: no simulator, tool, plot or test package."""
    script = Path(sys.executable).parent / "torquecomp"
    assert script.exists(), "the console script is installed with the package"
    imported = _imported([str(script), "run", "--help"])
    core = _dist_closure({"torquecomp"})
    optional: set[str] = set()
    for extra in metadata.metadata("torquecomp").get_all("Provides-Extra") or []:
        optional |= _dist_closure({"torquecomp"}, extra)
    optional -= core
    forbidden = {"vcan_sim", "torquecomp_tools", "torquecomp_fleet", "tools", "matplotlib"}
    forbidden |= _top_level_modules(optional)
    assert "firmware_py.commands.run" in imported
    # importlib.import_module (an entry point's load) escapes -X importtime: sys.modules does not
    loaded = _loaded("from firmware_py import cli; cli.build_parser('run')") - _loaded("")
    assert loaded >= {"firmware_py.commands.run", "firmware_py.cli"}
    imported |= loaded
    tops = {name.split(".")[0] for name in imported}
    assert tops & forbidden == set(), sorted(n for n in imported if n.split(".")[0] in forbidden)
    # and nothing outside the standard library, the firmware and its declared dependencies
    allowed = set(sys.stdlib_module_names) | {"firmware_py", "torquecomp_contract"}
    allowed |= _top_level_modules(core)
    attempted_only = {t for t in tops - allowed if not _installed(t)}  # failed optional probes
    assert tops - allowed - attempted_only == set()


def test_the_gateways_install_needs_no_fleet_dependency() -> None:
    """Dask and pyarrow come with the `fleet` extra only: `pip install torquecomp` has neither."""
    core = _dist_closure({"torquecomp"})
    fleet = _dist_closure({"torquecomp"}, "fleet") - core
    assert {"dask", "pyarrow"} <= fleet  # (the closure does not follow dask's own [distributed] extra)
    assert {"dask", "distributed", "pyarrow"} & core == set()


def test_fleet_without_its_extra_is_unavailable_with_the_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.util

    from torquecomp_fleet import cli as fleet_cli

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a)
    )
    with pytest.raises(CommandUnavailable, match=r"dask\[distributed\].*torquecomp\[fleet\]"):
        fleet_cli.add_parser(None)


def _loaded(code: str) -> set[str]:
    """`sys.modules` after running `code` in a fresh interpreter."""
    proc = subprocess.run(
        [sys.executable, "-c", f"import sys\n{code}\nprint(' '.join(sys.modules))"],
        capture_output=True, text=True, check=True, cwd=ROOT,
    )  # fmt: skip
    return set(proc.stdout.split())


def _installed(top: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(top) is not None
    except (ImportError, ValueError):
        return False


# -- import circles --------------------------------------------------------------------------------


def _modules() -> dict[str, Path]:
    """Every module of the product's packages, by dotted name."""
    found = {}
    for folder, name in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            found[".".join([name, *parts])] = path
    return found


def _imports(name: str, path: Path, modules: dict[str, Path]) -> Iterator[str]:
    """The product modules `name` imports anywhere in its source (functions, TYPE_CHECKING and
    `importlib.import_module("...")` with a literal name included)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            targets = [node.args[0].value]
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            # importing a.b.c runs a/__init__ and a/b/__init__ first: edges to those packages too
            while target and target != name:
                if not name.startswith(target + "."):  # a module's own packages are already running
                    yield target
                target = target.rpartition(".")[0]


def _import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: set(_imports(name, path, modules)) for name, path in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_circle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_the_import_graph_sees_relative_lazy_and_importlib_imports() -> None:
    graph = _import_graph()
    assert "firmware_py.codec" in graph["firmware_py.loop"]  # `from .codec import ...`
    assert "firmware_py.commands.run" in graph["firmware_py.cli"]  # `from .commands import run`
    assert "vcan_sim.scenarios" in graph["vcan_sim.cli"]
    assert "torquecomp_tools.bench.hil" in graph["torquecomp_tools.bench"]  # inside a function


def test_no_import_circles_in_the_product() -> None:
    assert _cycles(_import_graph()) == []


def test_each_package_imports_only_the_layers_below_it() -> None:
    breaches = []
    for module, targets in _import_graph().items():
        own = next(p for p in MAY_IMPORT if module == p or module.startswith(p + "."))
        for target in targets:
            layer = next(p for p in MAY_IMPORT if target == p or target.startswith(p + "."))
            if layer not in MAY_IMPORT[own]:
                breaches.append(f"{module} -> {target}")
    assert breaches == []


# -- plug-in subcommands ---------------------------------------------------------------------------


def _run(code: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)


def test_the_shipped_plugins_are_registered_through_entry_points() -> None:
    assert {p.name: p.target for p in cli.plugins()} == {
        "bench": "torquecomp_tools.bench:add_parser",
        "plot": "torquecomp_tools.plot:add_parser",
        "fleet": "torquecomp_fleet.cli:add_parser",
    }


def test_a_plugin_is_imported_only_when_its_command_is_asked_for() -> None:
    code = (
        "import sys\nfrom firmware_py import cli\n"
        "cli.build_parser('replay')\nprint('torquecomp_tools' in sys.modules)\n"
        "cli.build_parser('plot')\nprint('torquecomp_tools.plot' in sys.modules, "
        "'torquecomp_tools.bench' in sys.modules)\n"
    )
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "True", "False"]


def test_a_missing_simulator_leaves_bench_out_and_the_rest_working() -> None:
    hide = "import sys; sys.modules['vcan_sim'] = None\nfrom firmware_py import cli\n"
    proc = _run(hide + "sys.exit(cli.main(['--help']))")
    assert proc.returncode == 0, proc.stderr
    listed = proc.stdout.split("not available in this installation:")
    commands = {line.split()[0] for line in listed[0].splitlines() if line.startswith("    ")}
    assert commands >= {"dbc", "replay", "run", "plot"} and "bench" not in commands
    assert "bench: needs the simulator package vcan_sim" in listed[1]
    proc = _run(hide + "sys.exit(cli.main(['bench', 'hil', '--help']))")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "torquecomp bench: error: needs the simulator package vcan_sim, which is not installed"
    ]
    proc = _run(hide + "sys.exit(cli.main(['dbc', 'check']))")
    assert proc.returncode == 0, proc.stderr


class _FakePlugin:
    def __init__(self, monkeypatch: pytest.MonkeyPatch, target: str, load: object) -> None:
        plugin = cli.Plugin("fake", target, load)  # type: ignore[arg-type]
        monkeypatch.setattr(cli, "plugins", lambda: [plugin])


def test_a_plugin_missing_another_distribution_is_left_out(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def load() -> None:
        raise ModuleNotFoundError("No module named 'somelib'", name="somelib")

    _FakePlugin(monkeypatch, "fakepkg.cmd:add_parser", load)
    assert cli.main(["fake"]) == 2
    assert capsys.readouterr().err == "torquecomp fake: error: needs somelib, which is not installed\n"


def test_a_plugin_unavailable_by_its_own_check_says_why(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def add_parser(sub: object) -> None:
        raise CommandUnavailable("needs a licence dongle")

    _FakePlugin(monkeypatch, "fakepkg.cmd:add_parser", lambda: add_parser)
    assert cli.main(["fake", "--x"]) == 2
    assert capsys.readouterr().err == "torquecomp fake: error: needs a licence dongle\n"
    assert cli.main(["dbc", "check"]) == 0


def test_a_plugin_missing_its_own_module_is_a_bug_and_not_hidden(monkeypatch: pytest.MonkeyPatch) -> None:
    def load() -> None:
        raise ModuleNotFoundError("No module named 'fakepkg.gone'", name="fakepkg.gone")

    _FakePlugin(monkeypatch, "fakepkg.cmd:add_parser", load)
    with pytest.raises(ModuleNotFoundError):
        cli.main(["fake"])


def test_a_plugin_cannot_take_over_a_builtin_command(monkeypatch: pytest.MonkeyPatch) -> None:
    fake = metadata.EntryPoint("run", "fakepkg.run:add_parser", cli.ENTRY_POINT_GROUP)
    real = list(metadata.entry_points(group=cli.ENTRY_POINT_GROUP))
    monkeypatch.setattr(metadata, "entry_points", lambda group: [fake, *real])
    assert "run" not in {p.name for p in cli.plugins()}
    assert {"bench", "plot"} <= {p.name for p in cli.plugins()}


# -- the files describe the product ----------------------------------------------------------------

#: A reference to a numbered or a relative work period (the word, then a number, or "this" before it).
_WORK_PERIOD = re.compile(r"\bsessions?[- ]\d|\b(?:this|earlier|previous|last|next) sessions?\b", re.I)


def test_no_file_dates_its_content_by_work_period() -> None:
    """Results carry a date, a version or a commit; history lives in git, not in the files."""
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    found = []
    for name in tracked.stdout.splitlines():
        path = ROOT / name
        if path.suffix not in {".md", ".py", ".toml", ".sh", ".service", ".txt", ""} or not path.is_file():
            continue
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if _WORK_PERIOD.search(line):
                found.append(f"{name}:{number}: {line.strip()}")
    assert found == []
