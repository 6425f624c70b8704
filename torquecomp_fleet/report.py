"""`torquecomp fleet report DIR`: each engine's drift, the fleet's distribution of Ĉ, the figures.

A vehicle's drift rate is the weighted least-squares slope of its Ĉ against engine hours, per 100 h,
over one point per drive that adapted: Ĉ at the end of the drive's last adaptation period, at that
period's engine hours, weighted by 1/σ² with σ the law's standard uncertainty of Ĉ there (equal
weights for a law without one; a point whose σ is not finite weighs nothing). One point per drive,
because Ĉ carries from drive to drive and a drive's periods share its data: the last is the drive's
best estimate. A vehicle with fewer than `MIN_POINTS` such drives, or spread over less than
`MIN_SPAN_H`, has no rate. It is flagged when |rate| exceeds the threshold (default
`DEFAULT_THRESHOLD_PER_100H`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from firmware_py.errors import TorquecompError

#: Flag a vehicle whose Ĉ moves by more than this per 100 engine hours (by default).
DEFAULT_THRESHOLD_PER_100H = 0.02
#: Fewest drives with a converged period for a rate.
MIN_POINTS = 3
#: Least spread of those drives in engine hours for a rate, h.
MIN_SPAN_H = 1.0


@dataclass(frozen=True, slots=True)
class VehicleDrift:
    """One vehicle's figures: drives (failed ones too), engine hours its periods span (h), the drives
    that adapted (`points`), Ĉ at the end of the first and the latest of them (None: none), its
    drift rate and the rate's standard error per 100 h (None: too few points), and whether it is
    flagged."""

    vehicle_id: str
    drives: int
    failed_drives: int
    engine_hours: float
    points: int
    c_hat_first: float | None
    c_hat_latest: float | None
    rate_per_100h: float | None
    rate_se_per_100h: float | None
    flagged: bool


@dataclass(slots=True)
class FleetReport:
    """The report of one fleet run: per-vehicle drift and the points behind it."""

    threshold_per_100h: float
    vehicles: dict[str, VehicleDrift]
    #: vehicle -> (engine hours h, Ĉ, converged, start s since 1970 or NaN) of every period end
    periods: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    #: vehicle -> (engine hours h, Ĉ, σ) of the drive points the rate is fitted to
    points: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]

    def flagged(self) -> list[VehicleDrift]:
        """The flagged vehicles, the fastest-moving first."""
        return sorted(
            (v for v in self.vehicles.values() if v.flagged), key=lambda v: -abs(v.rate_per_100h or 0.0)
        )

    def as_dict(self) -> dict[str, Any]:
        """The `--json` object."""
        latest = [v.c_hat_latest for v in self.vehicles.values() if v.c_hat_latest is not None]
        rates = [v.rate_per_100h for v in self.vehicles.values() if v.rate_per_100h is not None]
        return {
            "vehicles": len(self.vehicles),
            "drives": sum(v.drives for v in self.vehicles.values()),
            "failed_drives": sum(v.failed_drives for v in self.vehicles.values()),
            "threshold_per_100h": self.threshold_per_100h,
            "c_hat_latest": _quantiles(latest),
            "rate_per_100h": _quantiles(rates),
            "flagged": [v.vehicle_id for v in self.flagged()],
            "per_vehicle": [asdict(v) for v in self.vehicles.values()],
        }


def _quantiles(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    q = np.quantile(np.asarray(values), [0.0, 0.05, 0.5, 0.95, 1.0])
    return dict(zip(("min", "p5", "median", "p95", "max"), (float(x) for x in q), strict=True))


def drift_weights(sigma: np.ndarray | None, n: int) -> np.ndarray:
    """Weights 1/σ², normalised: equal where no point has a σ (a law without one); where some do, a
    point without one (the law had no finite uncertainty: no information yet) weighs nothing."""
    if sigma is None or not np.any(np.isfinite(sigma) & (sigma > 0.0)):
        return np.full(n, 1.0 / n)
    good = np.isfinite(sigma) & (sigma > 0.0)
    w = np.where(good, 1.0 / np.where(good, sigma, 1.0) ** 2, 0.0)
    return np.asarray(w / w.sum())


def drift_rate(
    hours: np.ndarray, c_hat: np.ndarray, sigma: np.ndarray | None = None
) -> tuple[float | None, float | None]:
    """Weighted least-squares slope of `c_hat` against `hours` (h), per 100 h, and its standard
    error (from the residuals); weights `drift_weights(sigma)`. (None, None) for fewer than
    `MIN_POINTS` weighted points or a spread below `MIN_SPAN_H`."""
    w = drift_weights(sigma, len(hours))
    used = w > 0.0
    n = int(used.sum())
    if n < MIN_POINTS or float(np.ptp(hours[used])) < MIN_SPAN_H:
        return None, None
    x = hours - float(w @ hours)
    y = c_hat - float(w @ c_hat)
    sxx = float(w @ (x * x))
    slope = float(w @ (x * y)) / sxx
    r = y - slope * x
    se = math.sqrt(float(w @ (r * r)) * n / (n - 2) / (n * sxx))
    return 100.0 * slope, 100.0 * se


def build_report(out: Path, threshold_per_100h: float) -> FleetReport:
    """The report of the fleet run in `out` (TorquecompError if its tables are not there)."""
    paths = [out / "drives.parquet", out / "periods.parquet"]
    missing = [p.name for p in paths if not p.exists()]
    try:
        complete = json.loads((out / "fleet.json").read_text(encoding="utf-8")).get("complete") is True
    except (OSError, ValueError, AttributeError):
        complete = False
    if missing or not complete:
        what = f"no {', '.join(missing)}" if missing else "fleet.json does not say complete"
        raise TorquecompError(
            f"{out}: {what}: not a finished fleet run (torquecomp fleet run ... --out {out}"
            + (" --resume finishes it)" if (out / "fleet.json").exists() else ")")
        )
    try:
        drives = pq.read_table(paths[0], columns=["vehicle_id", "status"]).to_pydict()
        periods = pq.read_table(
            paths[1], columns=["vehicle_id", "drive", "engine_hours", "c_hat", "c_sigma", "converged", "end"]
        ).to_pydict()
    except Exception as exc:  # pyarrow's own error types
        raise TorquecompError(f"{out}: the tables cannot be read ({exc})") from None
    counts: dict[str, list[int]] = {}
    for vid, status in zip(drives["vehicle_id"], drives["status"], strict=True):
        entry = counts.setdefault(vid, [0, 0])
        entry[0] += 1
        entry[1] += status != "ok"
    by_vehicle: dict[str, list[tuple[int, float, float, bool, float, float]]] = {vid: [] for vid in counts}
    for vid, drive, hours, c_hat, sigma, converged, end in zip(
        periods["vehicle_id"], periods["drive"], periods["engine_hours"], periods["c_hat"],
        periods["c_sigma"], periods["converged"], periods["end"], strict=True,
    ):  # fmt: skip
        stamp = end.timestamp() if end is not None else math.nan
        sd = sigma if sigma is not None else math.nan
        by_vehicle.setdefault(vid, []).append((drive, hours, c_hat, bool(converged), stamp, sd))
    report = FleetReport(threshold_per_100h, {}, {}, {})
    for vid in sorted(by_vehicle):
        rows = by_vehicle[vid]
        last_of_drive: dict[int, tuple[float, float, float]] = {}
        for drive, hours, c_hat, _, _, sigma in rows:
            last_of_drive[drive] = (hours, c_hat, sigma)  # rows are in time order within a drive
        pts = [last_of_drive[d] for d in sorted(last_of_drive)]
        h = np.array([p[0] for p in pts], dtype=float)
        c = np.array([p[1] for p in pts], dtype=float)
        sd = np.array([p[2] for p in pts], dtype=float)
        rate, se = drift_rate(h, c, sd)
        all_h = np.array([r[1] for r in rows], dtype=float)
        total, failed = counts.get(vid, [0, 0])
        report.vehicles[vid] = VehicleDrift(
            vid, total, failed, float(np.ptp(all_h)) if len(all_h) else 0.0, len(pts),
            float(c[0]) if len(c) else None, float(c[-1]) if len(c) else None,
            rate, se, rate is not None and abs(rate) > threshold_per_100h,
        )  # fmt: skip
        report.periods[vid] = (
            all_h,
            np.array([r[2] for r in rows], dtype=float),
            np.array([r[3] for r in rows], dtype=bool),
            np.array([r[4] for r in rows], dtype=float),
        )
        report.points[vid] = (h, c, sd)
    return report


def render_text(report: FleetReport) -> str:
    """The summary table and the flagged vehicles, as printed."""
    d = report.as_dict()
    lines = [f"{d['vehicles']} vehicles, {d['drives']} drives ({d['failed_drives']} failed)"]
    for key, label in (("c_hat_latest", "latest C^"), ("rate_per_100h", "drift per 100 h")):
        q = d[key]
        if q is None:
            lines.append(f"{label:>16}: no vehicle has one")
        else:
            lines.append(
                f"{label:>16}: min {q['min']:+.4f}  p5 {q['p5']:+.4f}  median {q['median']:+.4f}  "
                f"p95 {q['p95']:+.4f}  max {q['max']:+.4f}"
            )
    flagged = report.flagged()
    lines.append(
        f"{len(flagged)} vehicles moved by more than {report.threshold_per_100h:g} per 100 h"
        + (":" if flagged else "")
    )
    if flagged:
        lines.append(
            f"  {'vehicle':<16} {'drives':>6} {'hours':>8} {'C^ first':>9} {'C^ latest':>9} {'per 100 h':>16}"
        )
    for v in flagged:
        se = f" ± {v.rate_se_per_100h:.4f}" if v.rate_se_per_100h is not None else ""
        lines.append(
            f"  {v.vehicle_id:<16} {v.drives:>6} {v.engine_hours:>8.1f} {v.c_hat_first or math.nan:>9.4f} "
            f"{v.c_hat_latest or math.nan:>9.4f} {v.rate_per_100h or 0.0:>+8.4f}{se}"
        )
    return "\n".join(lines)


def draw_figures(report: FleetReport, folder: Path, vehicle: str | None, max_panels: int) -> list[Path]:
    """The report's PNG figures in `folder`: C^ against engine hours per vehicle (small multiples of
    the `max_panels` fastest-moving, or `vehicle` alone, with its calendar time beside), and the
    fleet's distributions of the latest C^ and of the drift rates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    if vehicle is not None:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        _panel(axes[0], report, vehicle)
        _calendar_panel(axes[1], report, vehicle)
        path = folder / f"c_hat_{_safe(vehicle)}.png"
    else:
        order = sorted(report.vehicles.values(), key=lambda v: -abs(v.rate_per_100h or 0.0))[
            : max(1, max_panels)
        ]
        cols = math.ceil(math.sqrt(len(order)))
        rows = math.ceil(len(order) / cols)
        fig, grid = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False, sharey=True)
        for ax, v in zip(grid.flat, order, strict=False):
            _panel(ax, report, v.vehicle_id, small=True)
        for ax in list(grid.flat)[len(order) :]:
            ax.set_visible(False)
        fig.suptitle("C^ at the end of each adaptation period against engine hours")
        path = folder / "c_hat_vs_hours.png"
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)

    latest = [v.c_hat_latest for v in report.vehicles.values() if v.c_hat_latest is not None]
    rates = [v.rate_per_100h for v in report.vehicles.values() if v.rate_per_100h is not None]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.hist(latest, bins=max(5, min(40, len(latest) // 3 or 1)), color="tab:blue")
    a.set_xlabel("latest C^ per vehicle")
    a.set_ylabel("vehicles")
    b.hist(rates, bins=max(5, min(40, len(rates) // 3 or 1)), color="tab:orange")
    for x in (-report.threshold_per_100h, report.threshold_per_100h):
        b.axvline(x, color="k", ls="--", lw=1)
    b.set_xlabel("drift of C^ per 100 engine hours")
    fig.tight_layout()
    path = folder / "fleet_distribution.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)
    return written


def _safe(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text)


def _panel(ax: Any, report: FleetReport, vid: str, small: bool = False) -> None:
    hours, c_hat, converged, _ = report.periods[vid]
    ax.plot(hours[~converged], c_hat[~converged], "o", mfc="none", color="tab:gray", ms=3, label="period end")
    ax.plot(hours[converged], c_hat[converged], "o", color="tab:blue", ms=3, label="converged")
    h, c, sd = report.points[vid]
    v = report.vehicles[vid]
    if v.rate_per_100h is not None and len(h):
        w = drift_weights(sd, len(h))  # the fitted line runs through the weighted means
        x = np.array([h.min(), h.max()])
        line = float(w @ c) + v.rate_per_100h / 100.0 * (x - float(w @ h))
        ax.plot(x, line, "-", color="tab:red" if v.flagged else "k")
    rate = f"{v.rate_per_100h:+.3f}/100 h" if v.rate_per_100h is not None else "no rate"
    ax.set_title(f"{vid}: {rate}", fontsize=8 if small else 10, color="tab:red" if v.flagged else "k")
    ax.tick_params(labelsize=7 if small else 9)
    if not small:
        ax.set_xlabel("engine hours, h")
        ax.set_ylabel("C^")
        ax.legend(fontsize=8)


def _calendar_panel(ax: Any, report: FleetReport, vid: str) -> None:
    import datetime as dt

    _, c_hat, _, stamps = report.periods[vid]
    known = ~np.isnan(stamps)
    if not known.any():
        ax.text(0.5, 0.5, "no calendar time in the logs", ha="center", transform=ax.transAxes)
        return
    when = [dt.datetime.fromtimestamp(t, dt.UTC) for t in stamps[known]]
    ax.plot(when, c_hat[known], "o", ms=3, color="tab:blue")
    ax.set_xlabel("date (UTC)")
    ax.set_ylabel("C^")
    ax.tick_params(axis="x", labelrotation=30, labelsize=8)
