"""The site on a rotating Earth: gravity, Earth rate and the geographic frame ``x``.

Frame ``x`` is the local geographic frame ENU (x1 east, x2 north, x3 up) at the site.
"""


import numpy as np

from mcstudy.units import EARTH_RATE  # noqa: F401 - re-exported

EARTH_RADIUS_M = 6371000.0  #: mean Earth radius, m (spherical Earth of the flight model)




def normal_gravity(latitude_rad):
    """Normal gravity on the WGS-84 ellipsoid at zero height (Somigliana), m/s^2."""
    s2 = np.sin(latitude_rad) ** 2
    return 9.7803253359 * (1.0 + 0.00193185265241 * s2) / np.sqrt(1.0 - 0.00669437999013 * s2)
