"""Calibration fits: per-axis linear fits (Eq. 9, 16; Tables 1, 3) and the triad fits (Eq. 14, 15;
Tables 2, 4). The convex variants, Ferraris and hand-held methods live in their own modules
(``strapcal.fit.convex``, ``.ellipsoid``, ``.ferraris``, ``.handheld``) so that cvxpy is imported
only where it is used."""

from __future__ import annotations

from strapcal.fit.axis import POINTS, AxisFit, AxisFitResult, fit_axes, fit_line
from strapcal.fit.gravity import local_gravity
from strapcal.fit.triad import TriadFit, fit_acc_triad, fit_gyr_triad

__all__ = [
    "POINTS",
    "AxisFit",
    "AxisFitResult",
    "TriadFit",
    "fit_acc_triad",
    "fit_axes",
    "fit_gyr_triad",
    "fit_line",
    "local_gravity",
]
