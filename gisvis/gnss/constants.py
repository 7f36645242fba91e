"""Physical and system constants shared by :mod:`gisvis.gnss` and :mod:`gisvis.simulate`.

One definition each; every module imports from here.  Values are those of the
interface documents (IS-GPS-200, Galileo OS SIS ICD, BDS-SIS-ICD, GLONASS ICD).
"""

from __future__ import annotations

__all__ = [
    "STATE_COLUMNS",
    "C_MPS",
    "OMEGA_E",
    "OMEGA_E_BDS",
    "GM_GPS",
    "GM_GAL",
    "GM_BDS",
    "GLO_GM",
    "GLO_AE_M",
    "GLO_J2",
    "GLO_OMEGA_E",
    "SECONDS_PER_WEEK",
    "SECONDS_PER_DAY",
    "WEEK_NS",
    "DAY_NS",
]

#: Speed of light in vacuum (m/s).
C_MPS = 299_792_458.0

#: Earth rotation rate of WGS 84 / GPS, Galileo (GTRF) and QZSS (rad/s).
OMEGA_E = 7.2921151467e-5
#: Earth rotation rate of CGCS2000 / BeiDou (rad/s).
OMEGA_E_BDS = 7.292115e-5

#: Earth's gravitational constant (m^3/s^2): GPS/QZSS (WGS 84), Galileo, BeiDou (CGCS2000).
GM_GPS = 3.986005e14
GM_GAL = 3.986004418e14
GM_BDS = 3.986004418e14

#: GLONASS ICD (PZ-90): gravitational constant, equatorial radius, J2, rotation rate.
GLO_GM = 3.9860044e14
GLO_AE_M = 6378136.0
GLO_J2 = 1.0826257e-3
GLO_OMEGA_E = 7.292115e-5

SECONDS_PER_WEEK = 604_800
SECONDS_PER_DAY = 86_400
WEEK_NS = SECONDS_PER_WEEK * 1_000_000_000
DAY_NS = SECONDS_PER_DAY * 1_000_000_000

#: Columns of a satellite-state table (broadcast orbits and SP3 alike): ECEF position,
#: velocity, clock (c * dt, m) and clock drift (m/s).
STATE_COLUMNS = [
    "sv_x_m", "sv_y_m", "sv_z_m", "sv_vx_mps", "sv_vy_mps", "sv_vz_mps",
    "sv_clock_m", "sv_clock_drift_mps",
]
