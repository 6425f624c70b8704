"""Sample alignment: every continuous input taken at one instant, from its own frames' receive times.

The ECUs sample at their own instants, and the loop steps on its own clock, so at a step the
latest engine torque, motor speed and wheel speeds are of different ages (0 to one cycle each),
and a frame arriving next to a step boundary is sometimes in, sometimes out. The driveline
equation needs them at one instant: a motor torque 10 ms out of step with the speeds moves C by
about 0.05 in a drive cycle, and ECUs that all transmit in one burst next to the step boundary
(a common task layout) moved Ĉ by +0.2 to +0.3.

`SampleAligner.align` writes, for the step at t_s, each aligned quantity at t_s - delay_s,
linearly interpolated between its last two samples (their frames' receive times, recorded by
the codec in the `Measurement`'s `*_t_s` attributes), and copies everything else. With
`delay_s` the longest cycle time of the messages carrying them (10 ms), the instant always lies
between a quantity's last two samples, up to the bus jitter (beyond it the latest sample is held,
never extrapolated). Interpolating between samples is what the trapezoid rule of the default law
assumes anyway. The aligned sample times are all t_s - delay_s; a quantity without a receive time
(NaN: the ideal tier, a value not from a frame) passes through unchanged, as does one whose last
two samples are more than `max_span_s` apart (a gap, or the first sample).

Pure numerics: no clock (the step's time is an argument), no allocation per step. The step's
code is generated once per aligner (straight-line, one branch per message group), as the
codec's decoders are: a generic loop over the quantities cost 10 µs per step.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .generated import compile_source
from .measurement import Measurement

#: Sample-time attribute -> the quantities it times (one frame each), in state order.
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("engine_speed_t_s", ("engine_speed_rad_s",)),
    ("engine_torque_t_s", ("engine_torque_nominal_nm",)),
    ("motor_speed_t_s", ("motor_speed_rad_s",)),
    ("motor_torque_t_s", ("motor_torque_nm",)),
    ("input_shaft_speed_t_s", ("input_shaft_speed_rad_s",)),
    (
        "wheel_speed_t_s",
        ("wheel_speed_fl_rad_s", "wheel_speed_fr_rad_s", "wheel_speed_rl_rad_s", "wheel_speed_rr_rad_s"),
    ),
)

#: (quantity, its sample-time attribute) for every aligned quantity.
ALIGNED: tuple[tuple[str, str], ...] = tuple((q, a) for a, qs in GROUPS for q in qs)

#: Copied as received: discrete states, the torque parts and the latest frame's time.
COPIED: tuple[str, ...] = (
    "engine_torque_indicated_nm",
    "engine_torque_friction_nm",
    "isg_torque_nm",
    "engine_running",
    "gear",
    "shift_in_progress",
    "gearbox_clutch_engaged",
    "engine_clutch_state",
    "t_s",
)

_NAN = float("nan")
#: The shortest gap between two frames of one message a deep history (`SampleAligner.depth_for`)
#: is sized for, s: a road car's wheel speeds came 3 ms apart at their 1st percentile.
MIN_GAP_S = 0.002

AlignFunction = Callable[[Measurement, float, Measurement], None]


def _emit_untimed(lines: list[str], attribute: str, pairs: list[tuple[str, int]]) -> None:
    """A group's opening: its sample time read, and without one (NaN) its values copied as
    received; the code after it is the `else:` branch's."""
    lines.append(f"        tg = src.{attribute}")
    lines.append("        if tg != tg:  # no receive time: as received")
    lines.extend(f"            dst.{q} = src.{q}" for q, _ in pairs)
    lines.append(f"            dst.{attribute} = nan")
    lines.append("        else:")


def _finish(lines: list[str]) -> str:
    """The copied quantities, the return of `align`, and the whole source."""
    lines.extend(f"        dst.{name} = src.{name}" for name in COPIED)
    lines.append("    return align")
    return "\n".join(lines) + "\n"


def _source() -> str:
    """The generated `make()`, which returns `align(src, t_s, dst)` (see `SampleAligner.align`)
    with its state (per group the last two sample times, per quantity the last two values) in
    closure cells: a cell is one instruction to read, a list element three."""
    lines = ["def make():"]
    emit = lines.append
    cells = []
    k = 0
    for g, (_attribute, quantities) in enumerate(GROUPS):
        emit(f"    ct{g} = pt{g} = nan")
        cells += [f"ct{g}", f"pt{g}"]
        for _ in quantities:
            emit(f"    cv{k} = pv{k} = 0.0")
            cells += [f"cv{k}", f"pv{k}"]
            k += 1
    emit("    def align(src, t_s, dst):")
    emit(f"        nonlocal {', '.join(cells)}")
    emit("        t = t_s - delay")
    i = 0
    for g, (attribute, quantities) in enumerate(GROUPS):
        pairs = list(zip(quantities, range(i, i + len(quantities)), strict=True))
        i += len(quantities)
        _emit_untimed(lines, attribute, pairs)
        emit(f"            if tg != ct{g}:  # a new sample")
        emit(f"                pt{g} = ct{g}")
        emit(f"                ct{g} = tg")
        for q, j in pairs:
            emit(f"                pv{j} = cv{j}")
            emit(f"                cv{j} = src.{q}")
        emit(f"            span = tg - pt{g}")
        emit("            if 0.0 < span <= max_span:")
        emit(f"                w = (t - pt{g}) / span")
        emit("                if w >= 1.0:")
        lines.extend(f"                    dst.{q} = cv{j}" for q, j in pairs)
        emit("                elif w <= 0.0:")
        lines.extend(f"                    dst.{q} = pv{j}" for q, j in pairs)
        emit("                else:")
        lines.extend(f"                    dst.{q} = pv{j} + w * (cv{j} - pv{j})" for q, j in pairs)
        emit("            else:  # one sample so far, or a gap: the latest")
        lines.extend(f"                dst.{q} = cv{j}" for q, j in pairs)
        emit(f"            dst.{attribute} = t")
    return _finish(lines)


#: The groups cubic interpolation applies to (`SampleAligner.cubic`): the torques, whose
#: curvature linear interpolation between 33 ms frames turns into a bias of Ĉ (+0.0045 measured,
#: docs/laws.md section 9). The speeds stay linear: their interpolation showed no such bias, and
#: the polynomial's weights, above 1 between uneven gaps, would amplify their noise.
CUBIC_GROUPS = frozenset({"engine_torque_t_s", "motor_torque_t_s"})


def _deep_source(depth: int, cubic: bool = False) -> str:
    """The generated `make()` of an aligner that keeps each group's last `depth` samples (a ring
    of preallocated lists) and interpolates between the two around the instant, wherever in the
    history they are: for a delay longer than a message's gaps. The oldest kept sample is held
    for an instant before it; a bracket wider than `max_span` gives its later sample.

    With `cubic`, the interpolating polynomial of the four samples around the instant (two on
    either side), or of three (two before, one after) when the instant is in the newest gap:
    exact for a signal that is a cubic (a quadratic) over them. Linear interpolation between two
    samples h apart attenuates a signal by about 1 - (ωh)²/12 (it is off by half the product of
    the distances to the two samples times the curvature), which for 33 ms frames and an engine
    torque varied at 1-3 Hz is a bias of Ĉ of +0.5 %; the polynomials leave (ωh)⁴ terms."""
    lines = ["def make():"]
    emit = lines.append
    cells = []
    k = 0
    for g, (_attribute, quantities) in enumerate(GROUPS):
        emit(f"    tr{g} = [nan] * {depth}")
        emit(f"    h{g} = 0")
        emit(f"    n{g} = 0")
        cells += [f"h{g}", f"n{g}"]
        for _ in quantities:
            emit(f"    vr{k} = [0.0] * {depth}")
            k += 1
    emit("    def align(src, t_s, dst):")
    emit(f"        nonlocal {', '.join(cells)}")
    emit("        t = t_s - delay")
    i = 0
    for g, (attribute, quantities) in enumerate(GROUPS):
        pairs = list(zip(quantities, range(i, i + len(quantities)), strict=True))
        i += len(quantities)
        tr = f"tr{g}"
        group_cubic = cubic and attribute in CUBIC_GROUPS
        _emit_untimed(lines, attribute, pairs)
        emit(f"            if tg != {tr}[h{g}]:  # a new sample")
        emit(f"                h{g} = (h{g} + 1) % {depth}")
        emit(f"                {tr}[h{g}] = tg")
        for q, j in pairs:
            emit(f"                vr{j}[h{g}] = src.{q}")
        emit(f"                if n{g} < {depth}:")
        emit(f"                    n{g} += 1")
        emit(f"            a = h{g}  # the sample at or after the instant (the newest, to begin with)")
        emit("            b = -1  # the one before it, once found")
        emit("            kb = 0  # how far back b is")
        emit("            if t < tg:")
        emit(f"                for back in range(1, n{g}):")
        emit(f"                    p = (h{g} - back) % {depth}")
        emit(f"                    if {tr}[p] <= t:")
        emit("                        b = p")
        emit("                        kb = back")
        emit("                        break")
        emit("                    a = p")
        emit("            if b < 0:  # the instant after the newest, or before the oldest: held")
        lines.extend(f"                dst.{q} = vr{j}[a]" for q, j in pairs)
        emit("            else:")
        emit(f"                span = {tr}[a] - {tr}[b]")
        emit("                if 0.0 < span <= max_span:")
        body = "                    "
        if group_cubic:
            emit(f"{body}c = (h{g} - kb - 1) % {depth}  # the sample before b")
            emit(f"{body}x0 = {tr}[c]")
            emit(f"{body}x1 = {tr}[b]")
            emit(f"{body}x2 = {tr}[a]")
            emit(f"{body}if kb + 1 < n{g} and 0.0 < x1 - x0 <= max_span:")
            emit(f"{body}    e = (h{g} - kb + 2) % {depth}  # the sample after a")
            emit(f"{body}    x3 = {tr}[e]")
            emit(f"{body}    d0 = t - x0")
            emit(f"{body}    d1 = t - x1")
            emit(f"{body}    d2 = t - x2")
            emit(f"{body}    if kb >= 2 and 0.0 < x3 - x2 <= max_span:")
            emit(f"{body}        d3 = t - x3")
            emit(f"{body}        w0 = d1 * d2 * d3 / ((x0 - x1) * (x0 - x2) * (x0 - x3))")
            emit(f"{body}        w1 = d0 * d2 * d3 / ((x1 - x0) * (x1 - x2) * (x1 - x3))")
            emit(f"{body}        w2 = d0 * d1 * d3 / ((x2 - x0) * (x2 - x1) * (x2 - x3))")
            emit(f"{body}        w3 = d0 * d1 * d2 / ((x3 - x0) * (x3 - x1) * (x3 - x2))")
            lines.extend(
                f"{body}        dst.{q} = w0 * vr{j}[c] + w1 * vr{j}[b] + w2 * vr{j}[a] + w3 * vr{j}[e]"
                for q, j in pairs
            )
            emit(f"{body}    else:  # the newest gap: the quadratic through c, b, a")
            emit(f"{body}        w0 = d1 * d2 / ((x0 - x1) * (x0 - x2))")
            emit(f"{body}        w1 = d0 * d2 / ((x1 - x0) * (x1 - x2))")
            emit(f"{body}        w2 = d0 * d1 / ((x2 - x0) * (x2 - x1))")
            lines.extend(
                f"{body}        dst.{q} = w0 * vr{j}[c] + w1 * vr{j}[b] + w2 * vr{j}[a]" for q, j in pairs
            )
            emit(f"{body}else:  # no sample before b within the span: linear")
            body += "    "
        emit(f"{body}w = (t - {tr}[b]) / span")
        lines.extend(f"{body}dst.{q} = vr{j}[b] + w * (vr{j}[a] - vr{j}[b])" for q, j in pairs)
        emit("                else:  # a gap: the later sample")
        lines.extend(f"                    dst.{q} = vr{j}[a]" for q, j in pairs)
        emit(f"            dst.{attribute} = t")
    return _finish(lines)


class SampleAligner:
    """Evaluates the continuous inputs at t_s - `delay_s` (see the module docstring).

    Attributes:
        delay_s: how far behind the step the inputs are taken, s (fixed at construction).
        max_span_s: two samples further apart than this are not interpolated between, s.
        depth: the samples kept per message group: 2 (the last two), or more for a delay longer
            than a message's gaps (`depth_for`), the instant then found in that history.
        cubic: interpolate the torques (`CUBIC_GROUPS`) with the polynomial through four (three)
            samples around the instant instead of linearly between two (`_deep_source`; it keeps
            a deep history).
        align: `align(src, t_s, dst)` fills `dst` from `src` for the step at `t_s` (s, the
            loop's clock); generated straight-line code.
    """

    __slots__ = ("align", "cubic", "delay_s", "depth", "max_span_s")

    def __init__(self, delay_s: float, max_span_s: float = 0.1, depth: int = 2, cubic: bool = False) -> None:
        if not 0.0 <= delay_s < max_span_s:
            raise ValueError("delay_s: must lie in [0, max_span_s)")
        if depth < 2:
            raise ValueError("depth: must be at least 2 (samples)")
        self.delay_s = delay_s
        self.max_span_s = max_span_s
        if cubic and depth < 4:
            raise ValueError("depth: at least 4 (samples) for cubic interpolation")
        self.depth = depth
        self.cubic = cubic
        namespace: dict[str, object] = {"delay": delay_s, "max_span": max_span_s, "nan": _NAN}
        source = _source() if depth == 2 and not cubic else _deep_source(depth, cubic)
        compile_source(source, "align", "", namespace)
        make: Callable[[], AlignFunction] = namespace["make"]  # type: ignore[assignment]
        self.align: AlignFunction = make()

    @staticmethod
    def depth_for(delay_s: float, cycle_s: float, cubic: bool = False, min_gap_s: float = MIN_GAP_S) -> int:
        """The samples to keep for an alignment delay of `delay_s` (s): the last two when it is
        no longer than the slowest message's cycle `cycle_s` (s; the default delay), else enough
        for frames `min_gap_s` (s) apart to reach back beyond it; with `cubic`, at least the four
        its polynomial takes."""
        depth = 2 if delay_s <= cycle_s + 1e-9 else 2 + math.ceil(delay_s / min_gap_s)
        return max(depth, 4) if cubic else depth


#: The discrete states `StateDelay` holds back, in its ring's order.
DELAYED_STATES: tuple[str, ...] = (
    "engine_running",
    "gear",
    "shift_in_progress",
    "gearbox_clutch_engaged",
    "engine_clutch_state",
)


class StateDelay:
    """Holds the discrete states (`DELAYED_STATES`) back by a whole number of loop steps.

    The aligner takes the continuous inputs one alignment delay behind the step and copies the
    states as received, so the states lead the values by the delay; the enable logic (the clutch
    lock's debounce, the hold times around shifts) was designed with them one period ahead, the
    default delay of a contract whose slowest message comes every period. With a longer delay
    (`[loop] align_delay_s`, frames at irregular gaps) the states are held back by the delay less
    one period, in steps (`steps_for`), so that they lead by that one period again and a lock does
    not reach back into the slip before it. No allocation per step: a ring of fixed size.
    """

    __slots__ = ("_index", "_ring", "steps")

    def __init__(self, steps: int) -> None:
        if steps < 0:
            raise ValueError("steps: must be at least 0")
        self.steps = steps
        self._ring = [[0] * len(DELAYED_STATES) for _ in range(steps)]
        self._index = 0

    @staticmethod
    def steps_for(delay_s: float, period_s: float) -> int:
        """The steps to hold the states back for an alignment delay of `delay_s` (s) at a loop
        period of `period_s` (s): the delay less one period, rounded to steps, at least 0."""
        return max(0, round(delay_s / period_s) - 1)

    def apply(self, m: Measurement) -> None:
        """Replace `m`'s states by those of `steps` calls ago (the first `steps` calls: zeros, the
        states of a bus not heard yet), keeping the current ones for later."""
        if not self.steps:
            return
        slot = self._ring[self._index]
        self._index = (self._index + 1) % self.steps
        old = slot[0], slot[1], slot[2], slot[3], slot[4]
        slot[0] = m.engine_running
        slot[1] = m.gear
        slot[2] = m.shift_in_progress
        slot[3] = m.gearbox_clutch_engaged
        slot[4] = m.engine_clutch_state
        m.engine_running, m.gear, m.shift_in_progress, m.gearbox_clutch_engaged, m.engine_clutch_state = old
