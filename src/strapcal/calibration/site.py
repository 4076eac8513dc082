"""The calibration site: local gravity, declared once.

A project declares its site in ``pipeline.yaml`` (``params: {site: {gravity: 9.8012}}`` or
``{latitude_deg: 52.1, height_m: 40}``) and hands it to every stage that needs it; the one-shot
command takes ``--gravity`` or ``--latitude``/``--height``. Without a declaration the site is the
standard gravity ``g0 = 9.80665 m/s^2``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from strapcal.errors import ConfigError
from strapcal.fit.gravity import local_gravity
from strapcal.models import G0

__all__ = ["GRAVITY_RANGE", "Site"]

#: Plausible Earth gravity magnitudes [m/s^2] (poles 9.832, equator 9.780, high mountains lower).
GRAVITY_RANGE = (9.7, 9.9)


@dataclass(frozen=True)
class Site:
    """Where a unit was calibrated: the local gravity magnitude and how it was obtained."""

    gravity: float = G0
    source: str = "standard gravity g0"

    def __post_init__(self) -> None:
        g = self.gravity
        if not isinstance(g, int | float) or not math.isfinite(g):
            raise ConfigError(f"site gravity must be a number of m/s^2, got {g!r}")
        lo, hi = GRAVITY_RANGE
        if not lo < g < hi:
            raise ConfigError(
                f"site gravity {g!r} is not an Earth gravity ({lo}..{hi} m/s^2); give it in m/s^2"
            )
        object.__setattr__(self, "gravity", float(g))

    @classmethod
    def declared(
        cls,
        *,
        gravity: float | None = None,
        latitude_deg: float | None = None,
        height_m: float | None = None,
        where: str = "site",
    ) -> Site:
        """The site from a gravity value, or from latitude (and height), or ``g0``.

        Raises
        ------
        ConfigError
            Both a gravity and a latitude given, a height without a latitude, or values out of
            range; the message starts with ``where``.
        """
        if gravity is not None and latitude_deg is not None:
            raise ConfigError(f"{where}: give gravity or latitude_deg (with height_m), not both")
        if height_m is not None and latitude_deg is None:
            raise ConfigError(f"{where}: height_m needs latitude_deg")
        try:
            if gravity is not None:
                return cls(float(gravity), "declared gravity")
            if latitude_deg is not None:
                h = float(height_m or 0.0)
                g = local_gravity(latitude_deg=float(latitude_deg), height_m=h)
                return cls(g, f"WGS84 normal gravity at {float(latitude_deg):g} deg, {h:g} m")
        except (TypeError, ValueError):
            raise ConfigError(
                f"{where}: gravity, latitude_deg and height_m must be numbers"
            ) from None
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        return cls()

    @classmethod
    def from_mapping(cls, value: Mapping[str, Any] | None, *, where: str = "site") -> Site:
        """The site of a ``{gravity | latitude_deg, height_m}`` mapping (``None``: ``g0``)."""
        if value is None:
            return cls()
        if not isinstance(value, Mapping):
            raise ConfigError(
                f"{where} must be a mapping such as {{gravity: 9.81}} or "
                f"{{latitude_deg: 52.1, height_m: 40}}, got {value!r}"
            )
        unknown = sorted(set(value) - {"gravity", "latitude_deg", "height_m"})
        if unknown:
            raise ConfigError(
                f"{where}: unknown key {unknown[0]!r}; use gravity, or latitude_deg and height_m"
            )
        return cls.declared(
            gravity=value.get("gravity"),
            latitude_deg=value.get("latitude_deg"),
            height_m=value.get("height_m"),
            where=where,
        )
