"""Smartphone receiver profiles for the simulator.

A profile sets everything the phone adds to the propagated signals: C/N0
model, code and Doppler noise, multipath, clock bias and drift, inter-system
biases, dual-frequency tracking and the share of measurements with an
incomplete tracking state.  ``"pixel-like"`` imitates a dual-frequency
flagship (Pixel 5-7 class), ``"budget-like"`` a single-frequency phone with
noisier code, ``"ideal"`` a noise-free receiver (no noise, no multipath, no
reflections, nothing invalid) for invariant tests.
"""

from __future__ import annotations

import dataclasses

from gisvis.errors import ParameterError

__all__ = ["PhoneProfile", "PHONES", "get_phone"]


@dataclasses.dataclass(frozen=True)
class PhoneProfile:
    """Receiver model parameters.

    Attributes
    ----------
    name : str
    cn0_base_dbhz, cn0_slope_dbhz : float
        Direct-signal C/N0 ``base + slope * sin(el)`` (dB-Hz).
    cn0_sigma_db, cn0_tau_s : float
        AR(1) C/N0 fluctuation of direct signals (dB, correlation time s).
    nlos_atten_db : (float, float)
        Range of the per-pass reflection loss of a reflected signal (dB).
    nlos_cn0_sigma_db : float
        Extra C/N0 fluctuation of reflected signals (dB).
    cn0_threshold_dbhz : float
        Signals below are not tracked.
    l5_cn0_offset_db : float
        C/N0 of L5/E5a/B2a relative to L1 (dB).
    sigma_at_30_m : float
        Code noise sigma at 30 dB-Hz; ``sigma = k 10**(-cn0/20)``.
    noise_scale : float
        Multiplies every random error (0 = noise-free, the reported
        uncertainties stay).
    prr_sigma_mps, nlos_prr_sigma_mps : float
        Pseudorange-rate noise of direct / reflected signals (m/s).
    multipath_sigma_m, multipath_scale_m, multipath_tau_s : float
        Direct-signal multipath: AR(1) error of sigma
        ``multipath_sigma_m * exp(-wall_distance / multipath_scale_m)``.
    multipath_ratio : float
        Amplitude ratio of a coexisting reflection to the direct signal
        (code error ``ratio * min(extra, 15 m) * cos(phase)``, C/N0 fading).
    clock_bias_ns : float
        Initial receiver clock error range, +-ns (after FullBiasNanos).
    clock_drift_nsps, clock_drift_walk_nsps : float
        Initial drift range +- ns/s and its random walk per sqrt(s).
    isb_m : dict
        Inter-system (and inter-frequency) biases in m added to the
        pseudoranges, keyed by constellation letter or ``"G:L5"``-style
        signal keys.
    dual_frequency : bool
        Track L5 / E5a / B2a where the satellite sends it.
    invalid_fraction : float
        Share of GLONASS / BeiDou measurements logged without a decoded
        time of day / week (rejected by the reader).
    fix_q_h_m2ps, fix_q_v_m2ps : float
        Process noise (m^2/s per axis: east and north, up) of the
        constant-position Kalman filter that turns the phone's per-epoch
        all-satellite WLS into its ``Fix`` (:mod:`gisvis.simulate.fix`).
    fix_floor_m : float
        Floor of the WLS residual scale and of the reported fix accuracy.
    model : str
        ``Model`` of the log's version line.
    """

    name: str
    cn0_base_dbhz: float = 28.0
    cn0_slope_dbhz: float = 20.0
    cn0_sigma_db: float = 1.0
    cn0_tau_s: float = 5.0
    nlos_atten_db: tuple = (5.0, 15.0)
    nlos_cn0_sigma_db: float = 2.5
    cn0_threshold_dbhz: float = 17.0
    l5_cn0_offset_db: float = -3.0
    sigma_at_30_m: float = 3.0
    noise_scale: float = 1.0
    prr_sigma_mps: float = 0.1
    nlos_prr_sigma_mps: float = 0.6
    multipath_sigma_m: float = 2.0
    multipath_scale_m: float = 15.0
    multipath_tau_s: float = 8.0
    multipath_ratio: float = 0.3
    clock_bias_ns: float = 2000.0
    clock_drift_nsps: float = 80.0
    clock_drift_walk_nsps: float = 0.05
    isb_m: dict = dataclasses.field(default_factory=lambda: {
        "R": 25.0, "E": -4.0, "C": 12.0, "J": 0.5, "G:L5": -2.0, "E:E5a": -3.0, "C:B2a": 6.0,
        "J:L5": -2.0})
    dual_frequency: bool = True
    invalid_fraction: float = 0.02
    fix_q_h_m2ps: float = 0.5
    fix_q_v_m2ps: float = 0.5
    fix_floor_m: float = 1.0
    model: str = "pixel-like"


PHONES = {
    "pixel-like": PhoneProfile("pixel-like"),
    "budget-like": PhoneProfile("budget-like", cn0_base_dbhz=25.0, cn0_sigma_db=1.5, sigma_at_30_m=5.0,
                                prr_sigma_mps=0.2, nlos_prr_sigma_mps=1.0, multipath_sigma_m=3.0,
                                cn0_threshold_dbhz=19.0, clock_drift_nsps=300.0, dual_frequency=False,
                                invalid_fraction=0.05, fix_q_h_m2ps=1.0, fix_q_v_m2ps=1.0,
                                model="budget-like"),
    "ideal": PhoneProfile("ideal", cn0_sigma_db=0.0, nlos_cn0_sigma_db=0.0, noise_scale=0.0,
                          multipath_sigma_m=0.0, multipath_ratio=0.0, clock_drift_walk_nsps=0.0,
                          invalid_fraction=0.0, cn0_threshold_dbhz=0.0,
                          model="ideal"),
}


def get_phone(phone) -> PhoneProfile:
    """A :class:`PhoneProfile` by name (``"pixel-like"``, ``"budget-like"``, ``"ideal"``) or as given.

    Raises
    ------
    ParameterError
        Unknown name.
    """
    if isinstance(phone, PhoneProfile):
        return phone
    try:
        return PHONES[str(phone)]
    except KeyError:
        raise ParameterError(f"unknown phone profile {phone!r}; choose one of {sorted(PHONES)}") from None
