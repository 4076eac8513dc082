"""The calibration layer every path uses: the site, the per-axis conversion, one result type and
the calibration of one session (:mod:`strapcal.calibration.core`)."""

from strapcal.calibration.conversion import Conversion, si_conversion
from strapcal.calibration.result import Residuals, SensorResult
from strapcal.calibration.site import Site

__all__ = ["Conversion", "Residuals", "SensorResult", "Site", "si_conversion"]
