"""Calibration reports: the per-unit certificate and the fleet report, as self-contained HTML.

Both are pure functions of frames and params returning bytes: no file I/O (the packaged
templates are read like code), no clock, no randomness; the same inputs give byte-identical
files. Figures are hand-written SVG (see :mod:`strapcal.report.svg` for why), every user string
is escaped, and a unit whose upstream stages failed still gets a certificate that says why.
"""

from __future__ import annotations

from strapcal.report.checks import check_coefficients, check_residuals, residual_rms
from strapcal.report.fleet import FLEET_INPUTS, render_fleet_report, robust_z
from strapcal.report.noise import AllanResult, allan_deviation
from strapcal.report.params import Limits, ReportParams
from strapcal.report.unit import UNIT_INPUTS, render_unit_report

__all__ = [
    "FLEET_INPUTS",
    "UNIT_INPUTS",
    "AllanResult",
    "Limits",
    "ReportParams",
    "allan_deviation",
    "check_coefficients",
    "check_residuals",
    "render_fleet_report",
    "render_unit_report",
    "residual_rms",
    "robust_z",
]
