"""The module list the calibrating stages share in their ``modules=`` declarations.

Kept apart from :mod:`strapcal.stages._common` (and free of imports) so that a stage can name
it without importing the calibration core at module level.
"""

from __future__ import annotations

__all__ = ["COMMON_MODULES"]

#: What every stage importing strapcal.stages._common computes with: the calibration core and everything it
#: imports (the stages' ``modules=`` start from it; the stage contract test checks the closure).
COMMON_MODULES: tuple[str, ...] = (
    "strapcal.calibration.conversion",
    "strapcal.calibration.core",
    "strapcal.calibration.result",
    "strapcal.calibration.site",
    "strapcal.datasets",
    "strapcal.fit.ellipsoid",
    "strapcal.fit.ferraris",
    "strapcal.fit.gravity",
    "strapcal.fit.handheld",
    "strapcal.fit.observability",
    "strapcal.fit.residuals",
    "strapcal.fit.triad",
    "strapcal.fit.uncertainty",
    "strapcal.models",
    "strapcal.noise.model",
    "strapcal.protocols.loader",
    "strapcal.protocols.model",
    "strapcal.schemas",
    "strapcal.segment.select",
    "strapcal.segment.stats",
    "strapcal.sensors",
    "strapcal.stages._common",
    "strapcal.yamlsafe",
)
