"""Standard drive cycles (package data `vcan_sim/cycles/*.csv`, from NREL FASTSim; see its README)."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from importlib import resources

#: Scenario name -> cycle file.
CYCLE_FILES: dict[str, str] = {
    "wltc": "wltc_3b.csv",
    "udds": "udds.csv",
    "us06": "us06.csv",
    "hwfet": "hwfet.csv",
}


@dataclass(frozen=True, slots=True)
class DriveCycle:
    """A speed trace sampled every second.

    Attributes:
        name: the scenario name.
        speeds_m_s: vehicle speed at t = 0, 1, 2, ... s, m/s.
        grades: road grade (rise over run) at the same instants.
    """

    name: str
    speeds_m_s: tuple[float, ...]
    grades: tuple[float, ...]

    @property
    def duration_s(self) -> float:
        """Length of the cycle, s."""
        return float(len(self.speeds_m_s) - 1)

    def reference(self, t_s: float) -> tuple[float, float]:
        """Speed (m/s, linear between samples) and acceleration (m/s², of that segment) at `t_s` (s)."""
        v = self.speeds_m_s
        last = len(v) - 1
        if t_s <= 0.0:
            return v[0], 0.0
        if t_s >= last:
            return v[last], 0.0
        i = int(t_s)
        a = v[i + 1] - v[i]
        return v[i] + a * (t_s - i), a


def load_cycle(name: str) -> DriveCycle:
    """The cycle of scenario `name` (a key of CYCLE_FILES); ValueError if the file is malformed."""
    fname = CYCLE_FILES[name]
    text = (resources.files("vcan_sim") / "cycles" / fname).read_bytes().decode("utf-8-sig")
    rows = list(csv.DictReader(io.StringIO(text)))
    speeds: list[float] = []
    grades: list[float] = []
    for k, row in enumerate(rows):
        if float(row["cycSecs"]) != float(k):
            raise ValueError(f"{fname}: expected 1 s samples, row {k} has t = {row['cycSecs']}")
        speeds.append(float(row["cycMps"]))
        grades.append(float(row["cycGrade"]))
    if len(speeds) < 2:
        raise ValueError(f"{fname}: too few samples")
    return DriveCycle(name, tuple(speeds), tuple(grades))
