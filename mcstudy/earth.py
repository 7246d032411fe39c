"""The site on a rotating Earth: gravity, Earth rate and the geographic frame ``x``.

Frame ``x`` is the local geographic frame ENU (x1 east, x2 north, x3 up) at the site.
"""

from dataclasses import dataclass

import numpy as np

EARTH_RATE = 7.292115e-5  #: rad/s, Earth's sidereal rotation rate (WGS-84)


@dataclass(frozen=True)
class Site:
    """A stationary site.

    Attributes
    ----------
    latitude_rad : float
        Geodetic latitude, rad.
    gravity_m_per_s2 : float
        Magnitude of gravity (specific force at rest), m/s^2.
    earth_rate_rad_per_s : float
        Earth rotation rate, rad/s (0 switches Earth rotation off).
    """

    latitude_rad: float
    gravity_m_per_s2: float
    earth_rate_rad_per_s: float = EARTH_RATE

    @property
    def omega_x(self):
        """Absolute angular rate of frame ``x`` in ``x`` axes, rad/s, shape (3,)."""
        u = self.earth_rate_rad_per_s
        return np.array([0.0, u * np.cos(self.latitude_rad), u * np.sin(self.latitude_rad)])

    @property
    def f_x(self):
        """Specific force at rest in ``x`` axes (up), m/s^2, shape (3,)."""
        return np.array([0.0, 0.0, self.gravity_m_per_s2])


def normal_gravity(latitude_rad):
    """Normal gravity on the WGS-84 ellipsoid at zero height (Somigliana), m/s^2."""
    s2 = np.sin(latitude_rad) ** 2
    return 9.7803253359 * (1.0 + 0.00193185265241 * s2) / np.sqrt(1.0 - 0.00669437999013 * s2)
