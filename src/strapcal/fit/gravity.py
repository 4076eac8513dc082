"""Local gravity magnitude from latitude and height (WGS84 normal gravity).

Somigliana's closed formula for normal gravity on the WGS84 ellipsoid::

    g0(phi) = g_e (1 + k sin^2 phi) / sqrt(1 - e^2 sin^2 phi)

with the second-order free-air correction for the height ``h`` above the ellipsoid (NIMA TR8350.2,
Eq. 4-3)::

    g(phi, h) = g0(phi) [1 - 2/a (1 + f + m - 2 f sin^2 phi) h + 3 h^2 / a^2]
"""

from __future__ import annotations

import math

from strapcal.errors import ConfigError

__all__ = ["WGS84", "local_gravity"]

#: WGS84 constants: semi-major axis a [m], flattening f, equatorial and polar normal gravity
#: [m/s^2], first eccentricity squared, and m = omega^2 a^2 b / GM.
WGS84 = {
    "a": 6378137.0,
    "f": 1.0 / 298.257223563,
    "g_e": 9.7803253359,
    "g_p": 9.8321849378,
    "e2": 6.69437999014e-3,
    "m": 0.00344978650684,
}


def local_gravity(*, latitude_deg: float, height_m: float = 0.0) -> float:
    """Normal gravity [m/s^2] at geodetic latitude ``latitude_deg`` and ellipsoidal height ``height_m``.

    Examples
    --------
    >>> f"{local_gravity(latitude_deg=45.0):.5f}"
    '9.80620'
    """
    if not math.isfinite(latitude_deg) or abs(latitude_deg) > 90.0:
        raise ConfigError(f"latitude_deg={latitude_deg!r} must be within [-90, 90] degrees")
    if not math.isfinite(height_m) or not -12000.0 <= height_m <= 20000.0:
        raise ConfigError(f"height_m={height_m!r} must be within [-12000, 20000] m")
    a, f, g_e, g_p, e2, m = (WGS84[k] for k in ("a", "f", "g_e", "g_p", "e2", "m"))
    b = a * (1.0 - f)
    k = (b * g_p) / (a * g_e) - 1.0
    s2 = math.sin(math.radians(latitude_deg)) ** 2
    g0 = g_e * (1.0 + k * s2) / math.sqrt(1.0 - e2 * s2)  # Somigliana
    return g0 * (1.0 - 2.0 / a * (1.0 + f + m - 2.0 * f * s2) * height_m + 3.0 * height_m**2 / a**2)
