"""Unit conversion constants: the only place where non-SI units are defined.

Every constant converts *from* the unit in its name *to* SI: multiply a value in the
named unit by the constant to get SI, divide an SI value by it to get the named unit.
"""

import math

DEG = math.pi / 180.0  #: one degree in rad
HOUR = 3600.0  #: one hour in s
DEG_PER_H = DEG / HOUR  #: one deg/h in rad/s
MGAL = 1.0e-5  #: one mGal in m/s^2
G0 = 9.80665  #: standard gravity in m/s^2, used only for the unit (deg/h)/g
DEG_PER_H_PER_G = DEG_PER_H / G0  #: one (deg/h)/g in (rad/s)/(m/s^2)
MGAL_PER_RTHZ = MGAL  #: one mGal/sqrt(Hz) in (m/s^2)/sqrt(Hz)
KM = 1000.0  #: one km in m

#: Physical constants used as defaults (SI).
EARTH_RATE = 7.292115e-5  #: rad/s, Earth's sidereal rotation rate (WGS-84)
