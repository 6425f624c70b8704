"""The adaptive laws that estimate the torque constant C (pure numerics: no I/O, no clock).

``paper`` is the paper's law as published (`PaperLaw`); ``filtered_rls`` (`FilteredRlsLaw`, the
default) is the better-conditioned law. `make_law` builds one by name; `docs/laws.md` derives both
and reports what they achieve.
"""

from __future__ import annotations

from ..vehicle import VehicleParams
from .base import Law
from .filtered_rls import FilteredRlsLaw
from .paper import PaperLaw
from .params import (
    DEFAULT_LAW,
    LAW_PARAMS,
    PAPER_LAW,
    EstimatorParams,
    FilteredRlsParams,
    LawParams,
    PaperParams,
)

#: Law name -> its class.
LAWS: dict[str, type[Law]] = {PAPER_LAW: PaperLaw, DEFAULT_LAW: FilteredRlsLaw}

__all__ = [
    "DEFAULT_LAW",
    "LAWS",
    "LAW_PARAMS",
    "PAPER_LAW",
    "EstimatorParams",
    "FilteredRlsLaw",
    "FilteredRlsParams",
    "Law",
    "LawParams",
    "PaperLaw",
    "PaperParams",
    "make_law",
]


def make_law(
    name: str,
    vehicle: VehicleParams,
    params: LawParams | None = None,
    estimator: EstimatorParams | None = None,
) -> Law:
    """The law registered as `name`, with its `params` (None: defaults) and the shared `estimator` settings.

    KeyError for an unknown name; TypeError when `params` is not that law's parameter class.
    """
    cls = LAWS[name]
    expected = LAW_PARAMS[name]
    if params is not None and not isinstance(params, expected):
        raise TypeError(f"law {name!r} takes {expected.__name__}, not {type(params).__name__}")
    est = estimator if estimator is not None else EstimatorParams(law=name)
    return cls(vehicle, params, est)
