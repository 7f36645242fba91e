"""Satellite states from precise products (gisvis.gnss.precise) against the samples themselves,
held-out samples and the broadcast ephemerides of the same day."""

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import EphemerisError, ParameterError
from gisvis.gnss.orbits import sv_states
from gisvis.gnss.precise import clk_interp, sp3_states
from gisvis.gnss.readers.nav import read_nav
from gisvis.gnss.readers.sp3 import SP3Data, read_clk, read_sp3
from gisvis.gnss.timesys import C_MPS

# Nominal antenna phase-centre offsets along the body z axis (towards Earth):
# broadcast orbits of GPS, Galileo and (as this data shows) GLONASS refer to
# the APC, IGS SP3 to the centre of mass.  Typical IGS20 ANTEX z-offsets of
# the ionosphere-free centre: GPS IIR/IIF 0.8-1.6 m, Galileo FOC ~0.8 m,
# GLONASS-M ~2.3 m.
NOMINAL_PCO_M = {"G": 1.0, "E": 0.8, "R": 2.3}


def test_lagrange_recovers_held_out_samples(gnss_dir):
    full = read_sp3(gnss_dir / "sp3" / "COD0MGXFIN_20211180000_01D_05M_ORB.SP3")
    # Keep every other 5-min sample, interpolate the dropped ones (10-min grid).
    keep = np.arange(0, len(full.epochs_gps_s), 2)
    half = SP3Data(full.epochs_gps_s[keep], full.svs, full.pos_m[keep], full.clock_s[keep])
    drop = np.arange(11, len(full.epochs_gps_s) - 11, 2)
    gps = [s for s in full.svs if s[0] in "GE"]
    cols = [full.svs.index(s) for s in gps]
    sv = np.repeat(gps, len(drop))
    t = np.tile(full.epochs_gps_s[drop], len(gps))
    truth = full.pos_m[drop][:, cols].transpose(1, 0, 2).reshape(-1, 3)
    st = sp3_states(half, sv, t)
    good = np.isfinite(truth).all(1) & st.eph_ok.to_numpy()
    assert good.sum() > 500
    err = np.linalg.norm(st[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()[good] - truth[good], axis=1)
    assert err.max() < 0.02  # 2 cm on a 10-min grid
    # Velocity = derivative of the interpolant: compare with a central difference.
    h = 1.0
    a = sp3_states(full, sv[:50], t[:50] - h)
    b = sp3_states(full, sv[:50], t[:50] + h)
    m = sp3_states(full, sv[:50], t[:50])
    fd = (b[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy() - a[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()) / (2 * h)
    np.testing.assert_allclose(m[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy(), fd, atol=1e-4)


def test_clk_linear_interpolation_and_sp3_consistency(gnss_dir):
    clk = read_clk(gnss_dir / "clk" / "COD0MGXFIN_20211180000_01D_30S_CLK.CLK")
    r = clk.records[clk.records.sv == "G5"].iloc[:2]
    mid = r.gps_time_s.mean()
    c, drift = clk_interp(clk, ["G05"], [mid])
    assert c[0] == pytest.approx(r.clock_s.mean(), abs=1e-18)
    assert drift[0] == pytest.approx(np.diff(r.clock_s)[0] / 30.0, rel=1e-9)
    # The same analysis centre's SP3 clocks equal its CLK clocks at SP3 epochs.
    sp3 = read_sp3(gnss_dir / "sp3" / "COD0MGXFIN_20211180000_01D_05M_ORB.SP3")
    g5 = clk.records[clk.records.sv == "G5"].gps_time_s
    sel = (sp3.epochs_gps_s >= g5.min()) & (sp3.epochs_gps_s <= g5.max())  # CLK is trimmed to 1 h
    assert sel.sum() >= 10
    t = sp3.epochs_gps_s[sel]
    i = sp3.svs.index("G5")
    c, _ = clk_interp(clk, ["G05"] * len(t), t)
    np.testing.assert_allclose(c, sp3.clock_s[sel, i], atol=1e-10)  # ~3 cm: separate solutions
    gap, _ = clk_interp(clk, ["G05"], [mid], max_gap_s=10.0)
    assert np.isnan(gap[0])


def _broadcast_vs_sp3(nav_path, sp3, clk):
    nav = read_nav(nav_path)
    svs = sorted(set(nav.svs) & set(sp3.svs))
    sv = np.repeat(svs, len(sp3.epochs_gps_s))
    t = np.tile(sp3.epochs_gps_s, len(svs))
    b = sv_states(nav, sv, t)
    p = sp3_states(sp3, sv, t, clk=clk)
    ok = b.eph_ok.to_numpy() & p.eph_ok.to_numpy()
    gd = nav.records.groupby("sv").group_delay_s.first().reindex(sv).to_numpy()
    pb = b[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    pp = p[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    out = {}
    for c in "GRE":
        m = ok & np.char.startswith(sv.astype(str), c)
        if not m.any():
            continue
        up = pp[m] / np.linalg.norm(pp[m], axis=1)[:, None]
        # Broadcast APC = CoM + PCO * nadir  ->  CoM estimate = broadcast + PCO * up.
        d_raw = pb[m] - pp[m]
        d_cor = d_raw + NOMINAL_PCO_M[c] * up
        out[c] = dict(
            n=int(m.sum()),
            rms_raw=float(np.sqrt(np.mean(np.sum(d_raw**2, 1)))),
            rms=float(np.sqrt(np.mean(np.sum(d_cor**2, 1)))),
            radial=float(np.mean(np.sum(-d_raw * up, 1))),
            # Undo the L1 group delay: precise clocks refer to the iono-free combination.
            clk=(b.sv_clock_m.to_numpy() + C_MPS * gd)[m] - p.sv_clock_m.to_numpy()[m],
        )
    return out


@pytest.mark.parametrize("nav_name", ["BRDM00DLR_S_20230730000_01D_MN.rnx", "BRDC00WRD_S_20230730000_01D_MN.rnx"])
def test_broadcast_vs_precise_2023_073(gnss_dir, nav_name):
    """Every satellite/epoch shared by the trimmed files (GPS, GLONASS, Galileo).

    Time systems: CODE SP3/CLK are in GPST (header %c "GPS"); GLONASS
    broadcast epochs (UTC(SU)) are converted with 18 leap seconds by read_nav,
    BeiDou (absent from this SP3) with BDT = GPST - 14 s.
    Measured 3D RMS (raw -> with the nominal PCO): GPS 1.15 -> 0.54 (0.62) m,
    GLONASS 3.15 -> 2.24 m, Galileo 0.84 -> 0.27 m; the raw radial bias (~1.0,
    2.2, 0.8 m towards Earth) is the PCO.
    """
    sp3 = read_sp3(gnss_dir / "sp3" / "COD0OPSRAP_20230730000_01D_05M_ORB.SP3")
    clk = read_clk(gnss_dir / "clk" / "COD0OPSRAP_20230730000_01D_30S_CLK.CLK")
    res = _broadcast_vs_sp3(gnss_dir / "rinex" / "nav" / nav_name, sp3, clk)
    assert set(res) == {"G", "R", "E"}
    limits = {"G": 2.0, "E": 2.0, "R": 5.0}
    for c, r in res.items():
        assert r["n"] >= 6
        assert r["rms"] <= limits[c], (c, r)
        assert r["rms_raw"] <= limits[c] + NOMINAL_PCO_M[c], (c, r)
        assert 0.0 < r["radial"] < 3.0  # APC lies towards Earth from the CoM
        # Clocks (broadcast without its L1 group delay vs iono-free precise clocks):
        # a per-system datum offset, otherwise metre-level agreement.
        dc = r["clk"][np.isfinite(r["clk"])]
        if len(dc) > 1:
            # GLONASS: FDMA inter-frequency biases widen the spread.
            assert np.ptp(dc) < (2.0 if c != "R" else 5.0) and np.abs(dc).max() < 15.0


def test_sp3_states_outside_the_products_and_bad_order(gnss_dir):
    sp3 = read_sp3(gnss_dir / "sp3" / "COD0OPSRAP_20230730000_01D_05M_ORB.SP3")
    st = sp3_states(sp3, ["G05", "G05", "C30"], sp3.epochs_gps_s[[0, 0, 0]] + [0.0, -10.0, 0.0])
    assert st.eph_ok.tolist() == [True, False, False]
    with pytest.raises(EphemerisError):
        sp3_states(sp3, ["G05"], [sp3.epochs_gps_s[-1] + 3600])
    with pytest.raises(ParameterError):
        sp3_states(sp3, ["G05"], [sp3.epochs_gps_s[0]], order=0)
    # The SP3 clock of an exact epoch is returned as is (+ relativity).
    i = sp3.svs.index("G5")
    assert st.sv_clock_m[0] == pytest.approx(
        C_MPS * sp3.clock_s[0, i] - 2 * np.dot(st.iloc[0, :3].to_numpy(float), st.iloc[0, 3:6].to_numpy(float)) / C_MPS,
        abs=1e-6,
    )


def test_states_find_any_name_spelling(gnss_dir):
    """Any spelling of the query finds the canonical names (RINEX J01 / C06, the paper's B6)."""
    sp3 = read_sp3(gnss_dir / "sp3" / "COD0MGXFIN_20211180000_01D_05M_ORB.SP3")
    clk = read_clk(gnss_dir / "clk" / "COD0OPSRAP_20230730000_01D_30S_CLK.CLK")
    t = sp3.epochs_gps_s[3] + 100.0
    a = sp3_states(sp3, ["J193", "C6", "G5"], [t] * 3)
    b = sp3_states(sp3, ["J01", "B06", "G05"], [t] * 3)
    pd.testing.assert_frame_equal(a, b)
    assert a.eph_ok.all()
    t5 = clk.records.loc[clk.records.sv == "G5", "gps_time_s"].iloc[0]  # on a sample
    c1, _ = clk_interp(clk, ["G5"], [t5])
    c2, _ = clk_interp(clk, ["G05"], [t5])
    assert np.isfinite(c1[0]) and c1[0] == c2[0]
