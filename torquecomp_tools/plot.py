"""`torquecomp plot DIR`: figures like the paper's Figs. 2–8 from a replay or bench output folder.

Reads `DIR/trajectory.csv` (written by `torquecomp replay LOG --out DIR`, columns
`firmware_py.replay.TRAJECTORY_COLUMNS`) and, when present, `DIR/truth.csv` (`vcan-sim --truth`,
columns `vcan_sim.ideal.TRUTH_COLUMNS`) and `DIR/bench.json` / `DIR/summary.json` (a top-level
`c_true`). Writes one figure per file into `--out` (default DIR). Every time plot shades the
adaptation periods (state ADAPTING or CONVERGED); time runs in s from the start of the run.

The paper ("Adaptive engine torque compensation ...") shows one run per figure pair: Figs. 5 and 6
are Ĉ for C = 1 and C = 0.77, Figs. 7 and 8 the engine net torques for the same two cases. One
folder is one run, so:

==================================== ===================================================================
file                                 paper
==================================== ===================================================================
fig2_speeds.png                      Fig. 2, rotational speeds: engine, motor, wheel × i_t × i_f
fig3_torques.png                     Fig. 3, torques: engine net (nominal, compensated, true), motor
fig4_speeds_zoom.png                 Fig. 4, enlarged speeds around the first engine-clutch engagement
fig5_c_hat.png                       Fig. 5 (C = 1) or Fig. 6 (C = 0.77): Ĉ against the true C, ±1 % band
fig6_c_error.png                     none: Ĉ − C over time (with truth), else the law's excitation figure
fig7_torque_nominal_vs_estimated.png Fig. 7 (C = 1) or Fig. 8 (C = 0.77): nominal vs estimated net torque
fig8_state.png                       none: estimator state and reason over time
==================================== ===================================================================

"Estimated" engine net torque is Ĉ·T'_e_net (the compensated torque the service sends); the paper's
model-based estimate that drives the adaptation is not in trajectory.csv.

Truth alignment: the trajectory's times are log times. Without `--time-offset`, the offset is 0 when
the first trajectory time lies within the truth's time range, else floor(first trajectory time)
(the simulator's epoch is a whole second and frames start within its first 10 ms); without truth
it is floor(first trajectory time) too. Curves are decimated to at most `MAX_POINTS` points
each, keeping each bucket's minimum and maximum, so a 1-hour run plots in a few seconds; a shaded
adaptation period shorter than about a pixel is drawn a pixel wide.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from firmware_py.commands import add_config_option, config_from
from firmware_py.errors import CommandUnavailable, TorquecompError
from firmware_py.measurement import CLUTCH_LOCKED, CLUTCH_SLIPPING, CLUTCH_STATE_NAMES
from firmware_py.states import EstReason, EstState

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

Array = npt.NDArray[np.float64]

#: Most points drawn per curve (min/max decimation above it).
MAX_POINTS = 20_000
#: A shaded adaptation period is drawn at least 1/MIN_SPAN_FRACTION of the time axis wide.
MIN_SPAN_FRACTION = 800.0
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
INSTALL_HINT = "matplotlib is not installed: `pip install 'torquecomp[plot]'` (or `pip install matplotlib`)"

TRAJECTORY_REQUIRED = (
    "t_s", "c_hat", "compensated_torque_nm", "nominal_torque_nm", "state", "reason", "excitation",
    "engine_speed_rad_s", "motor_speed_rad_s", "wheel_speed_rad_s", "motor_torque_nm", "engine_clutch_state",
)  # fmt: skip
TRUTH_REQUIRED = ("t_s", "engine_torque_net_true_nm", "c_true_1")
TRUTH_OPTIONAL = ("gear_ratio_1",)

#: Engine-clutch state codes (HCU_1.EngClutchState).

FIGURES = (
    ("fig2_speeds", "Fig. 2"),
    ("fig3_torques", "Fig. 3"),
    ("fig4_speeds_zoom", "Fig. 4"),
    ("fig5_c_hat", "Figs. 5/6"),
    ("fig6_c_error", "-"),
    ("fig7_torque_nominal_vs_estimated", "Figs. 7/8"),
    ("fig8_state", "-"),
)

ADAPT_COLOR = "#2ca02c"
COLORS = {
    "engine": "#d62728",
    "motor": "#1f77b4",
    "wheel": "#7f7f7f",
    "nominal": "#ff7f0e",
    "estimated": "#1f77b4",
    "true": "#000000",
    "motor_torque": "#9467bd",
    "c_hat": "#1f77b4",
}


def add_parser(sub: Any) -> None:
    """Register `plot`; unavailable without matplotlib (the `plot` extra)."""
    if importlib.util.find_spec("matplotlib") is None:
        raise CommandUnavailable(INSTALL_HINT)
    p = sub.add_parser(
        "plot",
        help="figures like the paper's Figs. 2-8 from a replay or bench output folder (needs matplotlib)",
        description="Draw the paper's Figs. 2-8 (speeds, torques, enlarged speeds, C^, C^ error, nominal vs "
        "estimated engine net torque, estimator state) from DIR/trajectory.csv, with the truth "
        "(vcan-sim --truth; DIR/truth.csv, or --truth FILE) when present.",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="folder with trajectory.csv (replay --out)")
    p.add_argument(
        "--truth",
        type=Path,
        metavar="FILE",
        help="the simulator's truth file (vcan-sim --truth FILE; default: DIR/truth.csv when present)",
    )
    p.add_argument("--out", type=Path, metavar="DIR2", help="write the figures into DIR2 (default: DIR)")
    p.add_argument(
        "--format",
        choices=("png", "svg", "pdf"),
        default="png",
        help="file format: png (default), svg or pdf",
    )
    p.add_argument("--dpi", type=_positive_int, default=120, help="resolution of raster files (default 120)")
    p.add_argument(
        "--time-offset",
        type=float,
        metavar="S",
        help="subtract S from the trajectory's log times (default: see the module docs; "
        "aligns them to truth.csv's simulation time)",
    )
    p.add_argument(
        "--max-points",
        type=_positive_int,
        default=MAX_POINTS,
        metavar="N",
        help=f"most points per curve ({MAX_POINTS})",
    )
    add_config_option(p, dbc=False)
    p.set_defaults(func=_plot)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text}")
    return value


# --------------------------------------------------------------------------------------------- data


@dataclass(slots=True)
class RunData:
    """One run's data, times in s from the start of the run."""

    t: Array
    traj: dict[str, Array]
    offset_s: float
    truth_t: Array | None = None
    truth: dict[str, Array] | None = None
    #: The true C at the trajectory's times (truth.csv, or a constant from bench/summary.json).
    c_ref: Array | None = None
    c_ref_source: str = ""
    final_drive_ratio: float = 1.0
    notes: list[str] = field(default_factory=list)


def read_columns(path: Path, required: Sequence[str], optional: Sequence[str] = ()) -> dict[str, Array]:
    """The named columns of a CSV file with a header line, as float arrays (at least one row)."""
    try:
        with path.open("r", encoding="ascii", errors="replace") as f:
            header = f.readline()
    except OSError as exc:
        raise TorquecompError(f"{path}: cannot read: {exc.strerror or exc}") from None
    names = [h.strip() for h in header.strip().split(",")]
    missing = [name for name in required if name not in names]
    if not header.strip():
        raise TorquecompError(f"{path}: empty file, expected a header line and data rows")
    if missing:
        raise TorquecompError(f"{path}: missing columns {', '.join(missing)}")
    wanted = [*required, *(name for name in optional if name in names)]
    usecols = [names.index(name) for name in wanted]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": checked below
            data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=usecols, ndmin=2, dtype=np.float64)
    except ValueError as exc:
        raise TorquecompError(f"{path}: malformed CSV: {exc}") from None
    except OSError as exc:
        raise TorquecompError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if data.shape[0] == 0:
        raise TorquecompError(f"{path}: no data rows")
    if not np.isfinite(data[:, 0]).all():
        raise TorquecompError(f"{path}: malformed CSV: {wanted[0]} not finite in every row")
    return {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(wanted)}


def _read_c_true(folder: Path) -> tuple[float, str] | None:
    """A numeric top-level `c_true` from bench.json or summary.json (first found)."""
    for name in ("bench.json", "summary.json"):
        path = folder / name
        if not path.is_file():
            continue
        try:
            obj = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise TorquecompError(f"{path}: not readable JSON: {exc}") from None
        value = obj.get("c_true") if isinstance(obj, dict) else None
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            start = obj.get("c_start")
            if isinstance(start, int | float) and not isinstance(start, bool) and start != value:
                return float(value), f"{name}, end of a drift from {_fmt_c(float(start))}"
            return float(value), name
    return None


def load_run(
    folder: Path, time_offset: float | None, final_drive_ratio: float, truth_path: Path | None = None
) -> RunData:
    """Read DIR's trajectory (and truth, and a bench c_true) and align their times.

    `truth_path`: the truth file (`vcan-sim --truth`) when it is not DIR/truth.csv; named, it must exist."""
    if not folder.exists():
        raise TorquecompError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise TorquecompError(f"{folder}: not a folder")
    traj_path = folder / "trajectory.csv"
    if not traj_path.is_file():
        raise TorquecompError(f"{folder}: no trajectory.csv (`torquecomp replay LOG --out DIR` writes one)")
    traj = read_columns(traj_path, TRAJECTORY_REQUIRED)
    t_log = traj["t_s"]
    if truth_path is not None and not truth_path.is_file():
        raise TorquecompError(f"{truth_path}: no such truth file (vcan-sim --truth FILE writes one)")
    truth_path = truth_path or folder / "truth.csv"
    truth = read_columns(truth_path, TRUTH_REQUIRED, TRUTH_OPTIONAL) if truth_path.is_file() else None
    notes: list[str] = []
    if time_offset is None:
        if truth is not None and truth["t_s"][0] - 1.0 <= t_log[0] <= truth["t_s"][-1] + 1.0:
            time_offset = 0.0
        else:
            time_offset = float(math.floor(t_log[0]))
    t = t_log - time_offset
    run = RunData(t=t, traj=traj, offset_s=time_offset, final_drive_ratio=final_drive_ratio, notes=notes)
    if truth is not None:
        tt = truth["t_s"]
        if t[-1] < tt[0] or t[0] > tt[-1]:
            notes.append(
                f"truth.csv ({tt[0]:.2f}-{tt[-1]:.2f} s) does not overlap the trajectory "
                f"({t[0]:.2f}-{t[-1]:.2f} s, offset {time_offset:.3f} s): truth ignored, see --time-offset"
            )
        else:
            run.truth_t = tt
            run.truth = truth
            run.c_ref = np.interp(t, tt, truth["c_true_1"])
            run.c_ref_source = "truth.csv"
    if run.c_ref is None:
        found = _read_c_true(folder)
        if found is not None:
            run.c_ref = np.full_like(t, found[0])
            run.c_ref_source = found[1]
    if truth is None:
        notes.append("no truth.csv: true torque and gear-referred wheel speed not drawn")
    if run.c_ref is None:
        notes.append(
            "no true C (truth.csv or c_true in bench.json/summary.json): Ĉ drawn alone, "
            "fig6 shows the excitation figure instead of Ĉ − C"
        )
    return run


def decimate(t: Array, y: Array, max_points: int = MAX_POINTS) -> tuple[Array, Array]:
    """At most `max_points` (t, y) points: each bucket's minimum and maximum, in time order.

    NaN in a bucket makes both its points NaN (a gap in the line), so gaps survive.
    """
    n = t.size
    if n <= max_points:
        return t, y
    per = 2 * n // max(max_points - 2, 2) + 1  # samples per bucket; 2 points out per bucket
    m = n // per
    if m == 0:
        return t, y
    blocks = y[: m * per].reshape(m, per)
    base = np.arange(m, dtype=np.intp) * per
    i_min = blocks.argmin(axis=1) + base
    i_max = blocks.argmax(axis=1) + base
    idx = np.empty(2 * m + 2, dtype=np.intp)
    idx[0 : 2 * m : 2] = np.minimum(i_min, i_max)
    idx[1 : 2 * m : 2] = np.maximum(i_min, i_max)
    if m * per < n:  # the remainder as one more bucket
        rest = y[m * per :]
        a, b = m * per + int(rest.argmin()), m * per + int(rest.argmax())
        idx[-2:] = (min(a, b), max(a, b))
    else:
        idx = idx[: 2 * m]
    return t[idx], y[idx]


def adaptation_spans(t: Array, state: Array) -> list[tuple[float, float]]:
    """(start, end) times of the stretches with state ADAPTING or CONVERGED."""
    on = np.isin(state, (float(EstState.ADAPTING), float(EstState.CONVERGED)))
    if not on.any():
        return []
    edges = np.diff(np.concatenate(([0], on.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return [(float(t[a]), float(t[b]) + dt) for a, b in zip(starts, ends, strict=True)]


def first_engagement(t: Array, clutch: Array) -> tuple[float, float | None] | None:
    """(start of slipping, lock time or None) of the first engine-clutch engagement, or None."""
    locked = np.flatnonzero(clutch == CLUTCH_LOCKED)
    slipping = np.flatnonzero(clutch == CLUTCH_SLIPPING)
    if locked.size:
        i_lock = int(locked[0])
        before = slipping[slipping < i_lock]
        if before.size:
            open_before = np.flatnonzero(clutch[: int(before[-1])] != CLUTCH_SLIPPING)
            i_slip = int(open_before[-1]) + 1 if open_before.size else 0
        else:
            i_slip = i_lock
        return float(t[i_slip]), float(t[i_lock])
    if slipping.size:
        return float(t[int(slipping[0])]), None
    return None


def gear_referred_wheel_rpm(run: RunData) -> Array | None:
    """The measured wheel speed × i_t (truth's gear ratio) × i_f in rpm; None without truth."""
    if run.truth is None or run.truth_t is None or "gear_ratio_1" not in run.truth:
        return None
    i = np.clip(np.searchsorted(run.truth_t, run.t, side="right") - 1, 0, run.truth_t.size - 1)
    ratio = run.truth["gear_ratio_1"][i]
    ratio = np.where(ratio > 0.0, ratio, np.nan)
    return np.asarray(run.traj["wheel_speed_rad_s"] * ratio * run.final_drive_ratio * RAD_S_TO_RPM)


# ---------------------------------------------------------------------------------------- drawing


def _fmt_c(c: float) -> str:
    """C with two decimals, three when it needs them (1.00, 0.77, 0.885)."""
    return f"{c:.2f}" if abs(c * 100.0 - round(c * 100.0)) < 0.05 else f"{c:.3f}"


class Painter:
    """Draws the figures of one run; `matplotlib` is imported by the caller first."""

    def __init__(self, run: RunData, max_points: int, out: Path, fmt: str, dpi: int) -> None:
        from matplotlib.collections import PolyCollection
        from matplotlib.patches import Patch

        self._poly = PolyCollection
        self._patch = Patch
        self.run = run
        self.max_points = max_points
        self.out = out
        self.fmt = fmt
        self.dpi = dpi
        self.spans = adaptation_spans(run.t, run.traj["state"])
        self.written: list[Path] = []

    # helpers

    def figure(
        self, rows: int = 1, heights: Sequence[float] | None = None, left: float = 0.075
    ) -> tuple[Figure, list[Axes]]:
        """A figure with `rows` axes sharing the time axis, room on the right for the legends.

        A fixed layout (not `constrained`): each figure is drawn once, which halves the time.
        """
        from matplotlib.figure import Figure

        height = 5.5 if rows == 1 else 7.0
        fig = Figure(figsize=(12.0, height))
        fig.subplots_adjust(left=left, right=0.77, top=1.0 - 0.45 / height, bottom=0.55 / height, hspace=0.08)
        axes = fig.subplots(rows, 1, sharex=True, squeeze=False, height_ratios=heights)[:, 0]
        for ax in axes:
            ax.grid(True, alpha=0.3)
        return fig, list(axes)

    def line(self, ax: Axes, t: Array, y: Array, label: str, **kw: Any) -> None:
        td, yd = decimate(t, y, self.max_points)
        ax.plot(td, yd, label=label, linewidth=kw.pop("linewidth", 1.0), **kw)

    def band(self, ax: Axes, t: Array, lo: Array, hi: Array, label: str) -> None:
        """A grey band between `lo` and `hi` (smooth curves: thinned by a plain stride)."""
        step = max(1, -(-t.size // self.max_points))
        ax.fill_between(t[::step], lo[::step], hi[::step], color="k", alpha=0.12, linewidth=0, label=label)

    def shade(self, ax: Axes, t_lim: tuple[float, float] | None = None) -> bool:
        """Shade the adaptation periods (within `t_lim`); whether there were any."""
        spans = self.spans
        if t_lim is not None:
            spans = [(a, b) for a, b in spans if b >= t_lim[0] and a <= t_lim[1]]
        if not spans:
            return False
        lo, hi = t_lim if t_lim is not None else (float(self.run.t[0]), float(self.run.t[-1]))
        half = (hi - lo) / MIN_SPAN_FRACTION / 2.0  # a span stays at least ~1 px wide on a long run
        spans = [
            (a, b) if b - a >= 2.0 * half else ((a + b) / 2.0 - half, (a + b) / 2.0 + half) for a, b in spans
        ]
        verts = [((a, 0.0), (a, 1.0), (b, 1.0), (b, 0.0)) for a, b in spans]
        coll = self._poly(
            verts, transform=ax.get_xaxis_transform(), facecolor=ADAPT_COLOR, alpha=0.13, edgecolor="none"
        )
        coll.set_zorder(0)
        ax.add_collection(coll, autolim=False)
        return True

    def legend(self, ax: Axes, shaded: bool | None = None) -> None:
        """The legend outside on the right; with the shading's entry if `shaded` (None: if any span)."""
        handles, labels = ax.get_legend_handles_labels()
        if shaded if shaded is not None else bool(self.spans):
            handles.append(self._patch(facecolor=ADAPT_COLOR, alpha=0.25))
            labels.append("adaptation (ADAPTING/CONVERGED)")
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize="small")

    def time_axis(self, ax: Axes, lim: tuple[float, float] | None = None) -> None:
        ax.set_xlabel("time from the start of the run [s]")
        ax.set_xlim(lim if lim is not None else (float(self.run.t[0]), float(self.run.t[-1])))

    def save(self, fig: Figure, stem: str) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)
        path = self.out / f"{stem}.{self.fmt}"
        try:
            fig.savefig(path, dpi=self.dpi, format=self.fmt)
        except OSError as exc:
            raise TorquecompError(f"{path}: cannot write: {exc.strerror or exc}") from None
        self.written.append(path)

    def c_label(self) -> str:
        c = self.run.c_ref
        if c is None:
            return "true C unknown"
        if np.ptp(c) < 1e-9:
            return f"true C = {_fmt_c(float(c[0]))}"
        return f"true C {_fmt_c(float(c[0]))} → {_fmt_c(float(c[-1]))}"

    # figures

    def fig2_speeds(self) -> None:
        run, t = self.run, self.run.t
        wheel = gear_referred_wheel_rpm(run)
        if wheel is not None:
            fig, axes = self.figure()
        else:  # the raw wheel speed is an order of magnitude lower: its own panel
            fig, axes = self.figure(rows=2, heights=(2.0, 1.0))
        ax = axes[0]
        for a in axes:
            self.shade(a)
        self.line(ax, t, run.traj["engine_speed_rad_s"] * RAD_S_TO_RPM, "engine ω_e", color=COLORS["engine"])
        self.line(ax, t, run.traj["motor_speed_rad_s"] * RAD_S_TO_RPM, "motor ω_m", color=COLORS["motor"])
        if wheel is not None:
            self.line(ax, t, wheel, "wheel ω_w × i_t × i_f", color=COLORS["wheel"], linestyle="--")
        else:
            axw = axes[1]
            self.line(
                axw,
                t,
                run.traj["wheel_speed_rad_s"] * RAD_S_TO_RPM,
                "wheel ω_w (not gear-referred)",
                color=COLORS["wheel"],
            )
            axw.set_ylabel("wheel speed [rpm]")
            self.legend(axw, shaded=False)
        self.legend(ax)
        ax.set_ylabel("rotational speed [rpm]")
        ax.set_title("Rotational speeds (paper Fig. 2)")
        self.time_axis(axes[-1])
        self.save(fig, "fig2_speeds")

    def fig3_torques(self) -> None:
        run, t = self.run, self.run.t
        fig, (ax,) = self.figure()
        self.shade(ax)
        self.line(
            ax, t, run.traj["nominal_torque_nm"], "engine net, nominal T'_e_net", color=COLORS["nominal"]
        )
        self.line(
            ax,
            t,
            run.traj["compensated_torque_nm"],
            "engine net, compensated Ĉ·T'_e_net",
            color=COLORS["estimated"],
        )
        if run.truth is not None and run.truth_t is not None:
            self.line(
                ax,
                run.truth_t,
                run.truth["engine_torque_net_true_nm"],
                "engine net, true C·T'_e_net",
                color=COLORS["true"],
                linestyle=":",
                linewidth=1.2,
            )
        self.line(ax, t, run.traj["motor_torque_nm"], "motor T_m", color=COLORS["motor_torque"], alpha=0.8)
        ax.set_ylabel("torque [N·m]")
        ax.set_title("Engine net torque and motor torque (paper Fig. 3)")
        self.time_axis(ax)
        self.legend(ax)
        self.save(fig, "fig3_torques")

    def fig4_speeds_zoom(self) -> bool:
        run, t = self.run, self.run.t
        clutch = run.traj["engine_clutch_state"]
        found = first_engagement(t, clutch)
        if found is None:
            run.notes.append("fig4 skipped: no engine-clutch engagement (SLIPPING/LOCKED) in the trajectory")
            return False
        t_slip, t_lock = found
        end = (t_lock if t_lock is not None else t_slip) + 1.5
        lim = (max(float(t[0]), t_slip - 1.0), min(float(t[-1]), end))
        sel = (t >= lim[0] - 0.05) & (t <= lim[1] + 0.05)
        ts = t[sel]
        fig, (ax, axc) = self.figure(rows=2, heights=(3.0, 1.0), left=0.09)
        shaded = self.shade(ax, lim)
        self.shade(axc, lim)
        self.line(
            ax,
            ts,
            run.traj["engine_speed_rad_s"][sel] * RAD_S_TO_RPM,
            "engine ω_e",
            color=COLORS["engine"],
            linewidth=1.4,
        )
        self.line(
            ax,
            ts,
            run.traj["motor_speed_rad_s"][sel] * RAD_S_TO_RPM,
            "motor ω_m",
            color=COLORS["motor"],
            linewidth=1.4,
        )
        wheel = gear_referred_wheel_rpm(run)
        if wheel is not None:
            self.line(ax, ts, wheel[sel], "wheel ω_w × i_t × i_f", color=COLORS["wheel"], linestyle="--")
        marks = [(t_slip, "clutch slipping")] + ([(t_lock, "clutch locked")] if t_lock is not None else [])
        for x, text in marks:
            for a in (ax, axc):
                a.axvline(x, color="k", linewidth=0.8, linestyle="-.")
            ax.annotate(
                f" {text}\n t = {x:.2f} s",
                xy=(x, 0.02),
                xycoords=("data", "axes fraction"),
                fontsize="small",
                va="bottom",
            )
        ax.set_ylabel("rotational speed [rpm]")
        ax.set_title("Enlarged rotational speeds at the first engine-clutch engagement (paper Fig. 4)")
        self.legend(ax, shaded)
        axc.step(ts, clutch[sel], where="post", color="k", linewidth=1.0)
        axc.set_yticks(range(4), CLUTCH_STATE_NAMES, fontsize="small")
        axc.set_ylim(-0.4, 3.4)
        axc.set_ylabel("engine clutch")
        self.time_axis(axc, lim)
        self.save(fig, "fig4_speeds_zoom")
        return True

    def fig5_c_hat(self) -> None:
        run, t = self.run, self.run.t
        fig, (ax,) = self.figure()
        self.shade(ax)
        c = run.c_ref
        if c is not None:
            self.band(ax, t, c * 0.99, c * 1.01, "true C ± 1 %")
            label = f"{self.c_label()} ({run.c_ref_source})"
            self.line(ax, t, c, label, color=COLORS["true"], linestyle="--")
        self.line(ax, t, run.traj["c_hat"], "Ĉ (estimate)", color=COLORS["c_hat"], linewidth=1.4)
        paper = "paper Figs. 5/6"
        if c is not None and np.ptp(c) < 1e-9:
            if abs(float(c[0]) - 1.0) < 1e-6:
                paper = "paper Fig. 5, C = 1"
            elif abs(float(c[0]) - 0.77) < 1e-6:
                paper = "paper Fig. 6, C = 0.77"
        ax.set_title(f"Torque constant estimate Ĉ, {self.c_label()} ({paper})")
        ax.set_ylabel("torque constant C [-]")
        self.time_axis(ax)
        self.legend(ax)
        self.save(fig, "fig5_c_hat")

    def fig6_c_error(self) -> None:
        run, t = self.run, self.run.t
        fig, (ax,) = self.figure()
        self.shade(ax)
        c = run.c_ref
        if c is not None:
            err = run.traj["c_hat"] - c
            self.band(ax, t, -0.01 * c, 0.01 * c, "± 1 % of C")
            ax.axhline(0.0, color="k", linewidth=0.8)
            self.line(ax, t, err, "Ĉ − C", color=COLORS["c_hat"], linewidth=1.2)
            final = float(err[-1])
            ax.set_title(f"Estimation error Ĉ − C, {self.c_label()} (final {final:+.4f})")
            ax.set_ylabel("Ĉ − C [-]")
        else:
            self.line(ax, t, run.traj["excitation"], "excitation", color=COLORS["c_hat"])
            ax.set_ylim(-0.05, 1.05)
            ax.set_title("Excitation figure of the adaptive law (no true C for Ĉ − C)")
            ax.set_ylabel("excitation [-]")
        self.time_axis(ax)
        self.legend(ax)
        self.save(fig, "fig6_c_error")

    def fig7_torque_nominal_vs_estimated(self) -> None:
        run, t = self.run, self.run.t
        fig, (ax, axe) = self.figure(rows=2, heights=(2.0, 1.0))
        for a in (ax, axe):
            self.shade(a)
        nominal = run.traj["nominal_torque_nm"]
        estimated = run.traj["compensated_torque_nm"]
        self.line(ax, t, nominal, "nominal T'_e_net", color=COLORS["nominal"])
        self.line(ax, t, estimated, "estimated Ĉ·T'_e_net", color=COLORS["estimated"])
        if run.truth is not None and run.truth_t is not None:
            self.line(
                ax,
                run.truth_t,
                run.truth["engine_torque_net_true_nm"],
                "true C·T'_e_net",
                color=COLORS["true"],
                linestyle=":",
                linewidth=1.2,
            )
            true = np.interp(t, run.truth_t, run.truth["engine_torque_net_true_nm"])
            self.line(axe, t, nominal - true, "nominal − true", color=COLORS["nominal"])
            self.line(axe, t, estimated - true, "estimated − true", color=COLORS["estimated"])
            axe.set_ylabel("error [N·m]")
        else:
            self.line(axe, t, estimated - nominal, "estimated − nominal", color=COLORS["estimated"])
            axe.set_ylabel("difference [N·m]")
        axe.axhline(0.0, color="k", linewidth=0.8)
        ax.set_ylabel("engine net torque [N·m]")
        ax.set_title(f"Nominal vs estimated engine net torque, {self.c_label()} (paper Figs. 7/8)")
        self.legend(ax)
        self.legend(axe, shaded=False)
        self.time_axis(axe)
        self.save(fig, "fig7_torque_nominal_vs_estimated")

    def fig8_state(self) -> None:
        run, t = self.run, self.run.t
        fig, (ax, axr) = self.figure(rows=2, heights=(1.0, 1.6), left=0.13)
        for a in (ax, axr):
            self.shade(a)
        self.line(ax, t, run.traj["state"], "state", color="k", drawstyle="steps-post")
        ax.set_yticks([s.value for s in EstState], [s.name for s in EstState], fontsize="small")
        ax.set_ylim(-0.5, len(EstState) - 0.5)
        ax.set_ylabel("EstState")
        ax.set_title("Estimator state and reason")
        self.legend(ax)
        self.line(axr, t, run.traj["reason"], "reason", color="#8c564b", drawstyle="steps-post")
        axr.set_yticks([r.value for r in EstReason], [r.name for r in EstReason], fontsize="x-small")
        axr.set_ylim(-0.5, len(EstReason) - 0.5)
        axr.set_ylabel("EstReason")
        self.time_axis(axr)
        self.save(fig, "fig8_state")


# ------------------------------------------------------------------------------------------- command


def _plot(args: argparse.Namespace) -> int:
    try:
        import matplotlib
    except ImportError:
        print(f"torquecomp plot: {INSTALL_HINT}", file=sys.stderr)
        return 2
    del matplotlib
    final_drive = config_from(args).vehicle.final_drive_ratio
    run = load_run(args.dir, args.time_offset, final_drive, args.truth)
    out: Path = args.out if args.out is not None else args.dir
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TorquecompError(f"{out}: cannot create the folder: {exc.strerror or exc}") from None
    painter = Painter(run, args.max_points, out, args.format, args.dpi)
    painter.fig2_speeds()
    painter.fig3_torques()
    painter.fig4_speeds_zoom()
    painter.fig5_c_hat()
    painter.fig6_c_error()
    painter.fig7_torque_nominal_vs_estimated()
    painter.fig8_state()
    truth = f", truth.csv aligned with offset {run.offset_s:.3f} s" if run.truth is not None else ""
    print(f"{args.dir}: {run.t.size} steps, {len(painter.spans)} stretches in ADAPTING/CONVERGED{truth}")
    for note in run.notes:
        print(f"note: {note}")
    for path in painter.written:
        print(f"wrote {path}")
    return 0
