"""Assembling a running compensator from a `Config`: codec, estimator, loop (no I/O besides the DBC)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from . import topology
from .codec import FrameCodec
from .config import Config
from .errors import ConfigError
from .estimator import Estimator
from .laws import LAWS
from .loop import CompensatorLoop, FrameSink
from .plausibility import PlausibilityMonitor


@dataclass(slots=True)
class Compensator:
    """The parts of one compensator instance."""

    config: Config
    codec: FrameCodec
    estimator: Estimator
    loop: CompensatorLoop


def with_estimator_overrides(config: Config, law: str | None = None, c0: float | None = None) -> Config:
    """`config` with the law and/or the initial Ĉ replaced (command-line options); errors exit 2."""
    if law is None and c0 is None:
        return config
    if law is not None and law not in LAWS:
        raise ConfigError("--law", "", repr(law), f"one of: {', '.join(sorted(LAWS))}")
    try:
        estimator = dataclasses.replace(
            config.estimator,
            law=law if law is not None else config.estimator.law,
            c0=c0 if c0 is not None else config.estimator.c0,
        )
    except ValueError as exc:
        raise ConfigError(
            "--c0" if c0 is not None else "--law", "", repr(c0 if c0 is not None else law), str(exc)
        ) from None
    return dataclasses.replace(config, estimator=estimator)


def build_compensator(
    config: Config,
    sink: FrameSink,
    loop_class: type[CompensatorLoop] | None = None,
    freshness_start: int = 1,
) -> Compensator:
    """Codec from the contract, estimator from the vehicle and estimator settings, loop around both.

    `freshness_start`: the first freshness value of the signed output messages (`FrameCodec`)."""
    kind = config.vehicle.topology
    plausibility = None
    if config.plausibility is not None:
        supplied = {topology.slot(kind, q) for q in config.contract.inputs}
        if "engine_torque_nominal_nm" not in supplied and "engine_torque_indicated_nm" in supplied:
            supplied.add("engine_torque_nominal_nm")  # combined from its parts by the codec
        plausibility = PlausibilityMonitor(config.vehicle, config.plausibility, supplied)
    # the rates of change are checked on every sample, by the decoders
    codec = FrameCodec.from_contract(
        config.contract,
        config.vehicle,
        freshness_start,
        plausibility.rate_limits() if plausibility is not None else None,
        plausibility.report if plausibility is not None else None,
    )
    estimator = Estimator(config.vehicle, config.estimator, config.law_params[config.estimator.law])
    loop = (loop_class or CompensatorLoop)(
        codec,
        estimator,
        config.loop.period_s,
        sink,
        plausibility,
        config.loop.align_delay_s,
        config.loop.align_interpolation == "cubic",
    )
    return Compensator(config, codec, estimator, loop)
