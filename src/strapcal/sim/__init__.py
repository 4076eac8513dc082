"""A physically faithful IMU simulator: presets, unit truths, sessions and fleets.

>>> from strapcal import protocols
>>> from strapcal.sim import draw_unit, get_preset, simulate_session
>>> unit = draw_unit(get_preset("paper"), unit="sim-0001", seed=7)
>>> session = simulate_session(unit, protocols.get("paper_rate_table"), session="rate", seed=7)
>>> session.meta.sensor_model
'adxl202_adxrs150'

The simulator is pure (no file I/O); :mod:`strapcal.sim.io` writes sessions in the datasets
layout.
"""

from __future__ import annotations

from strapcal.sim.fleet import FleetSession, plan_fleet, session_id, simulate_fleet, unit_ids
from strapcal.sim.presets import PRESETS, Preset, get_preset, preset_names
from strapcal.sim.session import SEGMENT_TRUTH, SimOptions, SimSession, simulate_session
from strapcal.sim.truth import (
    UnitTruth,
    draw_unit,
    equivalent_triad,
    stable_int,
    truth_coefficients,
)

__all__ = [
    "PRESETS",
    "SEGMENT_TRUTH",
    "FleetSession",
    "Preset",
    "SimOptions",
    "SimSession",
    "UnitTruth",
    "draw_unit",
    "equivalent_triad",
    "plan_fleet",
    "get_preset",
    "preset_names",
    "session_id",
    "simulate_fleet",
    "simulate_session",
    "stable_int",
    "truth_coefficients",
    "unit_ids",
]
