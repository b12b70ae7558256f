"""The settings of a recorded run that scoring and figures need: push-rod lead, profile start and end.

Read from the bag's ``run.yaml`` (:attr:`~ehb_hil.bag.reader.RunData.meta`), else the defaults.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ehb_hil.bag.reader import RunData
from ehb_hil.params import SCHEMA

__all__ = ["run_settings", "profile_end", "scored_samples"]

#: The ball-screw lead of a run whose run.yaml names none (m).
_DEFAULT_LEAD = 0.005


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(value, Mapping):
        for key, item in value.items():
            out.update(_flatten(item, f"{prefix}{key}."))
    else:
        out[prefix[:-1]] = value
    return out


def _meta_number(meta: Mapping[str, Any], suffixes: Sequence[str]) -> float | None:
    flat = _flatten(meta)
    for suffix in suffixes:
        for key, value in flat.items():
            if (key == suffix or key.endswith("." + suffix)) and isinstance(value, (int, float)) \
                    and not isinstance(value, bool) and math.isfinite(value):
                return float(value)
    return None


def run_settings(data: RunData) -> tuple[float, float]:
    """The push-rod lead (m) and profile start (s) of a run, from its ``run.yaml`` or the defaults.

    The lead is the controller's ``observer.push_rod_lead`` (else ``push_rod_lead``, else the plant's
    ``push_rod.lead``, else 5 mm); the profile start is ``profile_start`` (else the reference's
    ``lead_in``, else its default).
    """
    lead = _meta_number(data.meta, ("push_rod_lead", "observer.push_rod_lead", "push_rod.lead"))
    start = _meta_number(data.meta, ("profile_start", "lead_in"))
    if lead is None or lead <= 0:
        lead = _DEFAULT_LEAD
    if start is None:
        start = float(SCHEMA["reference"]["lead_in"].default)
    return lead, start


def profile_end(data: RunData) -> float | None:
    """The run time at which a realtime run's profile ends (s); None for a lockstep run, or if unknown.

    From the reference's parameters in ``run.yaml`` (``lead_in`` + ``duration``), else from its
    ``profile_duration`` on ``/diagnostics``.
    """
    if data.meta.get("clock_mode") != "realtime":
        return None
    reference = (data.meta.get("parameters") or {}).get("reference") or {}
    try:
        end = float(reference["lead_in"]) + float(reference["duration"])
    except (KeyError, TypeError, ValueError):
        records = data.diagnostics.get("ehb_hil/reference", [])
        values = [v for v in (r.number("profile_duration") for r in records) if v is not None]
        end = values[-1] if values else math.nan
    return end if math.isfinite(end) and end > 0 else None


def scored_samples(data: RunData) -> slice | NDArray[np.bool_]:
    """The samples a run is scored on: all of a lockstep run, a realtime run's up to its profile's end.

    A lockstep run stops at ``run_duration``. A realtime rig cannot stop on the sample: the campaign
    stops it once the reference reports the profile's end, so the bag also holds up to a second of
    the last reference sample held, then the stop itself (the reference first: the controller then
    commands 0 N·m), which no controller is asked to track.

    Returns
    -------
    slice or numpy.ndarray of bool
        An index into the per-sample arrays of ``data``.
    """
    end = profile_end(data)
    return slice(None) if end is None else data.t <= end + 1e-9
