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

AlignFunction = Callable[[Measurement, float, Measurement], None]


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
        emit(f"        tg = src.{attribute}")
        emit("        if tg != tg:  # no receive time: as received")
        lines.extend(f"            dst.{q} = src.{q}" for q, _ in pairs)
        emit(f"            dst.{attribute} = nan")
        emit("        else:")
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
    lines.extend(f"        dst.{name} = src.{name}" for name in COPIED)
    emit("    return align")
    return "\n".join(lines) + "\n"


class SampleAligner:
    """Evaluates the continuous inputs at t_s - `delay_s` (see the module docstring).

    Attributes:
        delay_s: how far behind the step the inputs are taken, s (fixed at construction).
        max_span_s: two samples further apart than this are not interpolated between, s.
        align: `align(src, t_s, dst)` fills `dst` from `src` for the step at `t_s` (s, the
            loop's clock); generated straight-line code.
    """

    __slots__ = ("align", "delay_s", "max_span_s")

    def __init__(self, delay_s: float, max_span_s: float = 0.1) -> None:
        if not 0.0 <= delay_s < max_span_s:
            raise ValueError("delay_s: must lie in [0, max_span_s)")
        self.delay_s = delay_s
        self.max_span_s = max_span_s
        namespace: dict[str, object] = {"delay": delay_s, "max_span": max_span_s, "nan": _NAN}
        compile_source(_source(), "align", "", namespace)
        make: Callable[[], AlignFunction] = namespace["make"]  # type: ignore[assignment]
        self.align: AlignFunction = make()
