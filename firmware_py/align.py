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

from collections.abc import Callable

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

AlignFunction = Callable[[Measurement, float, Measurement], None]


def _source() -> str:
    """The generated `align(src, t_s, dst)` (see `SampleAligner.align`)."""
    lines = ["def align(src, t_s, dst):", "    t = t_s - delay"]
    emit = lines.append
    i = 0
    for g, (attribute, quantities) in enumerate(GROUPS):
        idx = list(range(i, i + len(quantities)))
        i += len(quantities)
        pairs = list(zip(quantities, idx, strict=True))
        emit(f"    tg = src.{attribute}")
        emit("    if tg != tg:  # no receive time: as received")
        for q, _ in pairs:
            emit(f"        dst.{q} = src.{q}")
        emit(f"        dst.{attribute} = nan")
        emit("    else:")
        emit(f"        if tg != ct[{g}]:  # a new sample")
        emit(f"            pt[{g}] = ct[{g}]")
        emit(f"            ct[{g}] = tg")
        for q, k in pairs:
            emit(f"            pv[{k}] = cv[{k}]")
            emit(f"            cv[{k}] = src.{q}")
        emit(f"        p = pt[{g}]")
        emit("        span = tg - p")
        emit("        if 0.0 < span <= max_span:")
        emit("            w = (t - p) / span")
        emit("            if w >= 1.0:")
        lines.extend(f"                dst.{q} = cv[{k}]" for q, k in pairs)
        emit("            elif w <= 0.0:")
        lines.extend(f"                dst.{q} = pv[{k}]" for q, k in pairs)
        emit("            else:")
        for q, k in pairs:
            emit(f"                a = pv[{k}]")
            emit(f"                dst.{q} = a + w * (cv[{k}] - a)")
        emit("        else:  # one sample so far, or a gap: the latest")
        lines.extend(f"            dst.{q} = cv[{k}]" for q, k in pairs)
        emit(f"        dst.{attribute} = t")
    lines.extend(f"    dst.{name} = src.{name}" for name in COPIED)
    return "\n".join(lines) + "\n"


class SampleAligner:
    """Evaluates the continuous inputs at t_s - `delay_s` (see the module docstring).

    Attributes:
        delay_s: how far behind the step the inputs are taken, s (fixed at construction).
        max_span_s: two samples further apart than this are not interpolated between, s.
        align: `align(src, t_s, dst)` fills `dst` from `src` for the step at `t_s` (s, the
            loop's clock); generated straight-line code.
    """

    __slots__ = ("_cur_t", "_cur_v", "_prev_t", "_prev_v", "align", "delay_s", "max_span_s")

    def __init__(self, delay_s: float, max_span_s: float = 0.1) -> None:
        if not 0.0 <= delay_s < max_span_s:
            raise ValueError("delay_s: must lie in [0, max_span_s)")
        self.delay_s = delay_s
        self.max_span_s = max_span_s
        # lists, not arrays: they hold the float objects the decoders made, where an array would
        # box a new one on every read
        n = len(ALIGNED)
        self._cur_v: list[float] = [0.0] * n
        self._prev_v: list[float] = [0.0] * n
        self._cur_t: list[float] = [_NAN] * len(GROUPS)
        self._prev_t: list[float] = [_NAN] * len(GROUPS)
        namespace: dict[str, object] = {
            "delay": delay_s,
            "max_span": max_span_s,
            "nan": _NAN,
            "ct": self._cur_t,
            "pt": self._prev_t,
            "cv": self._cur_v,
            "pv": self._prev_v,
        }
        exec(compile(_source(), "<torquecomp sample aligner>", "exec"), namespace)
        self.align: AlignFunction = namespace["align"]  # type: ignore[assignment]
