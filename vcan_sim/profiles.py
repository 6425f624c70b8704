"""Time profiles given on the command line: the true torque constant C(t) and the road grade. Pure.

C: ``X`` is constant; ``X:Y`` drifts linearly from X at t = 0 to Y at the end of the run.
Grade: ``G`` is a constant grade in percent; ``T0:G0,T1:G1,...`` (s:percent) is linear between the
points and constant outside them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

C_MIN = 0.05
C_MAX = 6.5


@dataclass(frozen=True, slots=True)
class CProfile:
    """True torque constant: `start` at t = 0, linear to `end` at `duration_s` (s), constant after."""

    start: float
    end: float
    duration_s: float

    def at(self, t_s: float) -> float:
        """C at time `t_s`, s."""
        if self.start == self.end or self.duration_s <= 0.0:
            return self.start
        x = t_s / self.duration_s
        x = 0.0 if x < 0.0 else 1.0 if x > 1.0 else x
        return self.start + (self.end - self.start) * x


def parse_c_true(spec: str, duration_s: float) -> CProfile:
    """`X` or `X:Y` as a CProfile over `duration_s`; ValueError with a one-line reason otherwise."""
    parts = spec.split(":")
    if len(parts) not in (1, 2):
        raise ValueError(f"--c-true {spec!r}: expected X or X:Y")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise ValueError(f"--c-true {spec!r}: not a number") from None
    for v in values:
        if not (C_MIN <= v <= C_MAX):
            raise ValueError(f"--c-true {spec!r}: C must lie in [{C_MIN}, {C_MAX}]")
    return CProfile(values[0], values[-1], duration_s)


@dataclass(frozen=True, slots=True)
class GradeProfile:
    """Road grade against time: points (t s, grade in percent), linear between, constant outside."""

    points: tuple[tuple[float, float], ...] = ((0.0, 0.0),)

    def angle_rad(self, t_s: float) -> float:
        """Grade angle at `t_s` (s), rad."""
        pts = self.points
        if t_s <= pts[0][0]:
            pct = pts[0][1]
        elif t_s >= pts[-1][0]:
            pct = pts[-1][1]
        else:
            pct = pts[-1][1]
            for (t0, g0), (t1, g1) in itertools.pairwise(pts):
                if t_s < t1:
                    pct = g0 + (g1 - g0) * (t_s - t0) / (t1 - t0)
                    break
        return math.atan(pct / 100.0)

    @property
    def constant(self) -> bool:
        """True when the grade never changes."""
        return len({g for _, g in self.points}) == 1


def parse_grade(spec: str) -> GradeProfile:
    """`G` or `T0:G0,T1:G1,...` as a GradeProfile; ValueError with a one-line reason otherwise."""
    try:
        if ":" not in spec:
            pct = float(spec)
            points: list[tuple[float, float]] = [(0.0, pct)]
        else:
            points = []
            for item in spec.split(","):
                t_txt, g_txt = item.split(":")
                points.append((float(t_txt), float(g_txt)))
    except ValueError:
        raise ValueError(f"--grade-percent {spec!r}: expected G or T0:G0,T1:G1,...") from None
    for k, (t, g) in enumerate(points):
        if not (math.isfinite(t) and math.isfinite(g)) or abs(g) > 30.0:
            raise ValueError(f"--grade-percent {spec!r}: grades must lie within ±30 %")
        if k and t <= points[k - 1][0]:
            raise ValueError(f"--grade-percent {spec!r}: times must increase")
    return GradeProfile(tuple(points))
