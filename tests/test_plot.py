"""`torquecomp plot DIR`: the paper's Figs. 2-8 from a replay folder (torquecomp_tools/plot.py)."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from firmware_py import cli
from firmware_py.config import default_config_path, load_config
from firmware_py.replay import TRAJECTORY_COLUMNS, run_replay
from torquecomp_tools import plot

FIGURES = [
    "fig2_speeds.png",
    "fig3_torques.png",
    "fig4_speeds_zoom.png",
    "fig5_c_hat.png",
    "fig6_c_error.png",
    "fig7_torque_nominal_vs_estimated.png",
    "fig8_state.png",
]
DPI = 60


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20 s paper run with C = 0.77: the simulator's log and truth, replayed into a folder."""
    work = tmp_path_factory.mktemp("plot")
    log, truth, out = work / "paper.log", work / "truth.csv", work / "replay"
    subprocess.run(
        [sys.executable, "-m", "vcan_sim.cli", "--scenario", "paper", "--duration", "20", "--c-true", "0.77",
         "--log", str(log), "--truth", str(truth)],
        check=True, capture_output=True,
    )  # fmt: skip
    run_replay(load_config(default_config_path()), log, out)
    shutil.copy(truth, out / "truth.csv")
    return out


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's IHDR; fails unless the file starts like a PNG."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name}: not a PNG"
    assert head[12:16] == b"IHDR"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_cli_registers_plot() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(["plot", "some/dir", "--dpi", "80"])
    assert args.func is plot._plot
    assert args.dir == Path("some/dir") and args.dpi == 80 and args.format == "png"


def test_writes_every_figure_with_truth(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "figs"
    assert cli.main(["plot", str(run_dir), "--out", str(out), "--dpi", str(DPI)]) == 0
    stdout = capsys.readouterr().out
    assert "truth.csv aligned with offset 1700000000.000 s" in stdout
    assert "note:" not in stdout  # truth present, an engagement present: nothing skipped
    for name in FIGURES:
        path = out / name
        assert f"wrote {path}" in stdout
        width, height = png_size(path)
        assert width == 12 * DPI and height in (int(5.5 * DPI), 7 * DPI), (name, width, height)
        assert 8_000 < path.stat().st_size < 2_000_000, name
    assert not (run_dir / FIGURES[0]).exists()  # --out honoured


def test_default_out_is_dir_and_no_truth(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shutil.copy(run_dir / "trajectory.csv", tmp_path / "trajectory.csv")
    assert cli.main(["plot", str(tmp_path), "--dpi", str(DPI)]) == 0
    stdout = capsys.readouterr().out
    assert "note: no truth.csv" in stdout and "note: no true C" in stdout
    for name in FIGURES:
        png_size(tmp_path / name)


def test_bench_json_c_true_is_the_reference(run_dir: Path, tmp_path: Path) -> None:
    shutil.copy(run_dir / "trajectory.csv", tmp_path / "trajectory.csv")
    (tmp_path / "bench.json").write_text(json.dumps({"c_true": 0.77, "c_start": 1.0}))
    run = plot.load_run(tmp_path, None, 3.2)
    assert run.c_ref is not None and run.c_ref_source.startswith("bench.json")
    assert np.all(run.c_ref == 0.77)
    assert not any("no true C" in note for note in run.notes)


def test_time_alignment(run_dir: Path, tmp_path: Path) -> None:
    run = plot.load_run(run_dir, None, 3.2)
    assert run.offset_s == 1_700_000_000.0
    assert 0.0 < run.t[0] < 0.02  # frames start within the first 10 ms of the simulation
    assert run.truth_t is not None and run.c_ref is not None
    np.testing.assert_allclose(run.c_ref, 0.77)
    assert plot.load_run(run_dir, 1_699_999_990.0, 3.2).t[0] == pytest.approx(10.0, abs=0.02)


def test_long_input_is_decimated_keeping_extremes() -> None:
    n = 360_000
    t = np.asarray(np.arange(n) * 0.01, dtype=np.float64)
    y = np.sin(t)
    y[123_457] = 50.0  # a one-sample spike must survive
    y[200_001] = np.nan  # and a gap
    td, yd = plot.decimate(t, y, 20_000)
    assert td.size <= 20_000 and np.all(np.diff(td) >= 0)
    assert np.nanmax(yd) == 50.0 and np.isnan(yd).any()
    assert np.nanmin(yd) == pytest.approx(-1.0, abs=1e-6)
    short = np.arange(10.0)
    assert plot.decimate(short, short, 20)[0] is short


def test_adaptation_spans_and_engagement() -> None:
    t = np.asarray(np.arange(10) * 0.01, dtype=np.float64)
    state = np.array([1, 2, 2, 1, 3, 3, 2, 1, 1, 2], dtype=float)
    spans = plot.adaptation_spans(t, state)
    np.testing.assert_allclose(spans, [(0.01, 0.03), (0.04, 0.07), (0.09, 0.10)])
    clutch = np.array([0, 1, 0, 0, 1, 1, 2, 2, 0, 1], dtype=float)
    assert plot.first_engagement(t, clutch) == pytest.approx((0.04, 0.06))
    assert plot.first_engagement(t, np.zeros(10)) is None


def write_trajectory(folder: Path, rows: int = 400, clutch: float = 0.0) -> None:
    """A synthetic trajectory: HOLD, then ADAPTING, the clutch in one state throughout."""
    cols = {name: np.zeros(rows) for name in TRAJECTORY_COLUMNS}
    cols["t_s"][:] = 1_700_000_000.0 + 0.011 + np.arange(rows) * 0.01
    cols["c_hat"][:] = np.linspace(1.0, 0.9, rows)
    cols["state"][rows // 2 :] = 2.0
    cols["engine_clutch_state"][:] = clutch
    cols["motor_speed_rad_s"][:] = 200.0
    data = np.column_stack([cols[name] for name in TRAJECTORY_COLUMNS])
    np.savetxt(
        folder / "trajectory.csv", data, delimiter=",", header=",".join(TRAJECTORY_COLUMNS), comments=""
    )


def test_no_engagement_skips_the_zoom_svg(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_trajectory(tmp_path)
    assert cli.main(["plot", str(tmp_path), "--format", "svg"]) == 0
    stdout = capsys.readouterr().out
    assert "note: fig4 skipped: no engine-clutch engagement" in stdout
    written = sorted(p.name for p in tmp_path.glob("*.svg"))
    assert written == sorted(name.replace(".png", ".svg") for name in FIGURES if "fig4" not in name)
    assert (tmp_path / "fig8_state.svg").read_text().lstrip().startswith("<?xml")


@pytest.mark.parametrize(
    ("setup", "expected"),
    [
        ("missing_dir", "no such folder"),
        ("no_trajectory", "no trajectory.csv"),
        ("empty", "empty file"),
        ("header_only", "no data rows"),
        ("bad_value", "malformed CSV"),
        ("short_row", "malformed CSV"),
        ("missing_column", "missing columns c_hat"),
        ("bad_truth", "truth.csv: malformed CSV"),
        ("bad_json", "bench.json: not readable JSON"),
    ],
)
def test_user_errors_are_one_line_exit_2(
    setup: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "run"
    if setup != "missing_dir":
        folder.mkdir()
    if setup not in ("missing_dir", "no_trajectory"):
        write_trajectory(folder, rows=20)
    traj = folder / "trajectory.csv"
    if setup == "empty":
        traj.write_text("")
    elif setup == "header_only":
        traj.write_text(",".join(TRAJECTORY_COLUMNS) + "\n")
    elif setup == "bad_value":
        traj.write_text(traj.read_text() + "1700000001.0,x" + ",0" * 10 + "\n")
    elif setup == "short_row":
        traj.write_text(traj.read_text() + "1700000001.0,1,2\n")
    elif setup == "missing_column":
        traj.write_text(traj.read_text().replace(",c_hat,", ",c_hut,", 1))
    elif setup == "bad_truth":
        (folder / "truth.csv").write_text("t_s,engine_torque_net_true_nm,c_true_1\n0.0,1.0,oops\n")
    elif setup == "bad_json":
        (folder / "bench.json").write_text("{not json")
    assert cli.main(["plot", str(folder)]) == 2
    captured = capsys.readouterr()
    line = one_error_line(captured.err)
    assert line.startswith("torquecomp plot: error: ") and expected in line, line
    assert captured.out == ""


def test_missing_matplotlib_prints_the_install_hint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    write_trajectory(tmp_path)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # `import matplotlib` raises ImportError
    assert cli.main(["plot", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    line = one_error_line(captured.err)
    assert "pip install 'torquecomp[plot]'" in line and "pip install matplotlib" in line
    assert not list(tmp_path.glob("*.png"))


def test_cli_without_matplotlib_installed_still_starts(tmp_path: Path) -> None:
    """The parser and `--help` do not import matplotlib (it is an optional extra)."""
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from firmware_py import cli\n"
        f"sys.exit(cli.main(['plot', {str(tmp_path)!r}]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "pip install 'torquecomp[plot]'" in one_error_line(proc.stderr)
