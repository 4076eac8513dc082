"""strapcal: declarative calibration pipeline for low-cost MEMS IMUs.

The reference method is Sahawneh & Jarrah, "Development and calibration of low cost MEMS IMU for UAV
applications": per-axis linear fits (Tables 1 and 3) and triad least squares on the norm residual
(Tables 2 and 4), iterated to convergence, with honest uncertainties and observability checks.
"""

from __future__ import annotations

__all__ = ["__version__"]

__version__ = "0.1.0"
