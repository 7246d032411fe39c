"""The closed-loop calibration scheme: the INS's own leveling (and optionally
gyrocompass) loops stay closed while the program's rate is added to the torque commands.

The loop works in model-frame axes on the measurement the filter also uses,
``z = (f1', f2') - (f_y1, f_y2)`` (the deviation of the accelerometers from the specific
force the program expects), as the INS of a level platform would: with the tilt signals
``e1 = z2 / g ~ beta_1`` and ``e2 = -z1 / g ~ beta_2`` (exact when level; during a tilt
the loop sees them reduced by the cosine of the tilt and mixed with azimuth), integrators
``I += e h``, and the rate correction added to the command over the next step
(zero-order hold)::

    u_1 = -(k1 e1 + k2 I1),   u_2 = -(k1 e2 + k2 I2),
    u_3 = c I1  (azimuth held: a gyrocompass loop)   or 0 (azimuth free)

With ``k1 = 2 zeta w_n``, ``k2 = w_n^2``, ``w_n = 2 pi / T`` a level tilt obeys
``beta'' + k1 beta' + k2 beta = 0`` (critically damped for ``zeta = 1``); a constant drift
is integrated out. The gyrocompass gain ``c = k2 / (tau u cos(lat))`` drives the azimuth
toward ``nu_1 / (u cos lat)`` with time constant ``tau``.
"""

from dataclasses import dataclass

import numpy as np

SCHEMES = ("open-loop", "closed-loop")
AZIMUTH_MODES = ("free", "held")


@dataclass(frozen=True)
class LoopConfig:
    """The ``[calibration]`` section.

    Attributes
    ----------
    scheme : str
        ``"open-loop"`` (the loops are open; the default) or ``"closed-loop"``.
    leveling_period_s : float
        Natural period ``T`` of the second-order leveling loop, s.
    damping : float
        Damping ratio ``zeta`` (1: critically damped).
    azimuth : str
        ``"free"`` or ``"held"`` (gyrocompass loop).
    azimuth_time_constant_s : float
        Time constant ``tau`` of the gyrocompass loop, s.
    gain_scale : float
        Multiplies every gain (0 opens the loops while keeping the scheme: a test case).
    """

    scheme: str = "open-loop"
    leveling_period_s: float = 600.0
    damping: float = 1.0
    azimuth: str = "free"
    azimuth_time_constant_s: float = 1800.0
    gain_scale: float = 1.0

    @property
    def closed(self):
        return self.scheme == "closed-loop"

    def gains(self, site):
        """``(k1 [1/s], k2 [1/s^2], c [1/s^2 per rad/s... see module])`` as an array of 3;
        zeros for the open-loop scheme."""
        if not self.closed:
            return np.zeros(3)
        wn = 2.0 * np.pi / self.leveling_period_s
        k1, k2 = 2.0 * self.damping * wn, wn * wn
        ucos = site.earth_rate_rad_per_s * np.cos(site.latitude_rad)
        c = k2 / (self.azimuth_time_constant_s * ucos) if (
            self.azimuth == "held" and ucos > 0) else 0.0
        return self.gain_scale * np.array([k1, k2, c])
