"""End-to-end sessions: exact log round trip, ideal-phone WLS invariant, labels, determinism, bad input."""

import gzip

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import CoverageError, InsufficientSatellitesError, OutputExistsError, ParameterError
from gisvis.gnss.readers.android import read_android
from gisvis.gnss.geometry import add_sv_states
from gisvis.geo import meridian_convergence
from gisvis.horizon.sweep import load_dsm
from gisvis.sample import campus_stations
from gisvis.simulate.scenario import read_session, scenario_session, simulate_session, write_session

STATIONS = {s["station_id"]: s for s in campus_stations()}


@pytest.fixture(scope="module")
def hr1():
    return scenario_session("high_rise", duration_s=10)


@pytest.fixture(scope="module")
def ideal():
    return scenario_session("low_rise", duration_s=6, phone="ideal")


def _wls(obs):
    """Tiny numpy WLS: x, y, z + one clock per (constellation, signal); Gauss-Newton."""
    out = []
    for t, g in obs.groupby("gps_time_ns"):
        S = g[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
        pr = (g.pseudorange_m + g.sv_clock_m - g.iono_m - g.tropo_m).to_numpy()
        keys = (g.constellation + g.signal).to_numpy()
        uk = np.unique(keys)
        x = np.zeros(3 + len(uk))
        for _ in range(10):
            d = S - x[:3]
            r = np.linalg.norm(d, axis=1)
            A = np.zeros((len(g), len(x)))
            A[:, :3] = -d / r[:, None]
            A[np.arange(len(g)), 3 + np.searchsorted(uk, keys)] = 1.0
            res = pr - (r + x[3 + np.searchsorted(uk, keys)])
            x += np.linalg.lstsq(A, res, rcond=None)[0]
        out.append(x[:3])
    return np.array(out)


def test_log_round_trip_is_exact(hr1):
    """read_android of the written log gives back the simulated pseudoranges and rates."""
    m = hr1.measurements
    mm = m.merge(hr1.raw[["gps_time_ns", "sv", "signal", "pseudorange_m", "prr_mps"]],
                 on=["gps_time_ns", "sv", "signal"], suffixes=("", "_log"))
    assert len(mm) == int(m.valid.sum()) == len(hr1.raw)
    assert np.abs(mm.pseudorange_m - mm.pseudorange_m_log).max() < 1e-6
    assert np.abs(mm.prr_mps - mm.prr_mps_log).max() < 1e-9
    # rows with an incomplete state are written and then filtered by the reader
    full = read_android_text(hr1.log_text, keep_invalid=True)
    assert len(full) == len(m)
    assert set(full.loc[~full.valid, "reject_reason"]) <= {"state: time of week/day not known"}


def read_android_text(text, **kw):
    import os
    import tempfile

    fd, p = tempfile.mkstemp(suffix=".txt")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    try:
        return read_android(p, **kw).raw
    finally:
        os.unlink(p)


def test_ideal_phone_wls_recovers_truth_to_mm(ideal):
    raw = ideal.raw.copy()  # read_android's names find the nav records directly
    truth = ideal.truth[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()
    rx = truth[0] + 50.0  # start 87 m off; two iterations of the corrections
    for _ in range(3):
        obs = add_sv_states(raw, nav=ideal.nav, receiver_ecef=np.broadcast_to(rx, (len(raw), 3)))
        est = _wls(obs)
        rx = est.mean(axis=0)
    assert np.abs(est - truth).max() < 2e-3
    # every received ideal signal is a direct one
    assert set(ideal.labels.loc[ideal.labels.received, "path"]) == {"LOS"}


def test_solve_wls_agrees(ideal):
    wls = pytest.importorskip("gisvis.gnss.wls")
    raw = ideal.raw.copy()  # read_android's names find the nav records directly
    truth = ideal.truth[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()
    obs = add_sv_states(raw, nav=ideal.nav, receiver_ecef=truth[0])
    fixes = wls.solve_wls(obs, clocks="signal", signals="all")
    assert np.abs(fixes[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy() - truth).max() < 2e-3


def test_labelled_los_rays_clear_the_dsm(hr1, sample_dir):
    """Independent check: dense numpy sampling along every LOS-labelled ray finds no cell above it."""
    from test_sim_propagation import brute_blocked

    arr, grid = load_dsm(sample_dir / "campus_dsm.tif")
    tr = hr1.truth.iloc[0]
    conv = meridian_convergence(grid.crs, tr.x_m, tr.y_m)[0]
    lab = hr1.labels[(hr1.labels.truth_gps_time_ns == hr1.truth.gps_time_ns[0]) & (hr1.labels.signal != "L5")]
    lab = lab.drop_duplicates("sv")
    assert lab.los.any() and (~lab.los).any()
    for _, r in lab.iterrows():
        blocked = brute_blocked(arr, grid, tr.x_m, tr.y_m, tr.z_m, r.el_deg, r.az_deg - conv, step=0.02)
        if r.los:
            assert not blocked, r.sv
        else:
            assert brute_blocked(arr, grid, tr.x_m, tr.y_m, tr.z_m, r.el_deg, r.az_deg - conv, step=0.02,
                                 margin_m=0.75), r.sv


def test_labels_are_consistent(hr1):
    lab = hr1.labels
    nlos = lab[lab.path == "NLOS-reflected"]
    assert len(nlos) and (nlos.extra_delay_m > 0).all() and (nlos.extra_delay_m < 2 * 80).all()
    assert nlos[["reflector_x_m", "reflector_y_m", "reflector_z_m"]].notna().all().all()
    assert lab.loc[lab.path == "LOS", "extra_delay_m"].isna().all()
    assert not lab.loc[lab.path == "blocked", "received"].any()
    # NLOS pseudorange errors carry the extra path; direct ones only noise
    rec = lab[lab.received]
    assert (rec.loc[rec.path == "NLOS-reflected", "pr_error_m"] - rec.loc[rec.path == "NLOS-reflected",
            "extra_delay_m"]).abs().max() < 40
    assert rec.loc[rec.path == "LOS", "pr_error_m"].abs().median() < 5
    # reflected signals are weaker
    assert rec.loc[rec.path == "NLOS-reflected", "cn0_dbhz"].mean() < rec.loc[rec.path == "LOS", "cn0_dbhz"].mean()


def test_open_field_sees_more_than_canyon(hr1):
    of = scenario_session("open_field", duration_s=3)
    share = lambda s: (s.labels.path == "LOS").mean()  # noqa: E731
    assert share(of) > 0.9 > 0.5 > share(hr1)


def test_same_seed_same_bytes_other_seed_differs():
    a = scenario_session("tall_buildings", duration_s=4, seed=5)
    b = scenario_session("tall_buildings", duration_s=4, seed=5)
    c = scenario_session("tall_buildings", duration_s=4, seed=6)
    assert a.log_text == b.log_text
    assert a.log_text != c.log_text


def test_write_session_files(hr1, tmp_path):
    paths = write_session(hr1, tmp_path / "s")
    with pytest.raises(OutputExistsError):
        write_session(hr1, tmp_path / "s")
    back = read_session(tmp_path / "s")
    pd.testing.assert_frame_equal(back["log"].raw, hr1.raw, check_dtype=False)
    assert len(back["labels"]) == len(hr1.labels)
    assert back["meta"]["params"]["seed"] == 0
    gz = write_session(hr1, tmp_path / "z", compress=True)
    assert gzip.decompress(gz["log"].read_bytes()).decode() == paths["log"].read_text()
    pd.testing.assert_frame_equal(read_android(gz["log"]).raw, hr1.raw, check_dtype=False)
    t = pd.read_csv(paths["truth"])
    assert np.allclose(t[["x_m", "y_m"]].to_numpy(), hr1.truth[["x_m", "y_m"]].to_numpy(), atol=1e-4)


@pytest.mark.parametrize("env", ["open_field", "tall_buildings"])
def test_shipped_gzip_session_reads_directly(sample_dir, env):
    """The shipped .gz sample sessions: read_android opens the log itself and its names find
    read_nav's records with no conversion; the states' elevation/azimuth from the truth
    position reproduce the simulator's labels (written to 0.1 deg)."""
    from gisvis.gnss.geometry import add_el_az
    from gisvis.gnss.readers.nav import read_nav

    d = sample_dir / "sessions" / env
    log = read_android(d / "gnss_log.txt.gz")
    nav = read_nav(d / "nav.rnx.gz")
    truth = pd.read_csv(d / "truth.csv")
    rx = truth[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy()[0]  # static session
    obs = add_el_az(add_sv_states(log.raw, nav=nav, receiver_ecef=rx), rx)
    assert obs.eph_ok.all()
    assert set(obs.sv) <= set(nav.svs) and any(s.startswith("J19") for s in obs.sv)
    lab = pd.read_csv(d / "labels.csv.gz")
    m = obs.merge(lab, on=["gps_time_ns", "sv", "signal"], suffixes=("", "_lab"))
    assert len(m) == len(obs)
    assert np.abs(m.el_deg - m.el_deg_lab).max() < 0.06
    assert np.abs((m.az_deg - m.az_deg_lab + 180) % 360 - 180).max() < 0.06
    # read_session (the simulator's reader) gives the same table
    pd.testing.assert_frame_equal(read_session(d)["log"].raw, log.raw)


def test_walked_track(sample_dir):
    st = STATIONS["LR1"]
    track = [(0.0, st["x_m"], st["y_m"]), (5.0, st["x_m"], st["y_m"] + 7.0)]
    s = simulate_session(sample_dir / "campus_dsm.tif", track=track, duration_s=6, rate_hz=1)
    assert np.allclose(np.diff(s.truth.y_m), 1.4)
    assert len(s.raw) > 0


def test_zero_length_session_raises(sample_dir):
    st = STATIONS["OF1"]
    for kw in ({"duration_s": 0}, {"rate_hz": 0}, {"duration_s": 0.1, "rate_hz": 1}):
        with pytest.raises(ParameterError):
            simulate_session(sample_dir / "campus_dsm.tif", (st["x_m"], st["y_m"]), **kw)


def test_no_satellites_raises(sample_dir):
    st = STATIONS["OF1"]
    with pytest.raises(InsufficientSatellitesError):
        simulate_session(sample_dir / "campus_dsm.tif", (st["x_m"], st["y_m"]), duration_s=2, mask_deg=90)
    from gisvis.simulate.constellation import synthetic_nav
    from gisvis.simulate.scenario import _start_gps

    nav = synthetic_nav(_start_gps("2023-03-14T02:00:00", None), duration_s=10)
    nav.records["health"] = 1.0
    with pytest.raises(InsufficientSatellitesError):
        simulate_session(sample_dir / "campus_dsm.tif", (st["x_m"], st["y_m"]), duration_s=2, nav=nav)


def test_truth_outside_dsm_raises(sample_dir):
    with pytest.raises(CoverageError):
        simulate_session(sample_dir / "campus_dsm.tif", (0.0, 0.0), duration_s=2)


def test_bad_phone_and_track(sample_dir):
    st = STATIONS["OF1"]
    with pytest.raises(ParameterError):
        simulate_session(sample_dir / "campus_dsm.tif", (st["x_m"], st["y_m"]), duration_s=2, phone="nokia")
    with pytest.raises(ParameterError):
        simulate_session(sample_dir / "campus_dsm.tif", track=[(0, st["x_m"], st["y_m"])], duration_s=5)
