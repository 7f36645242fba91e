"""RINEX writer: read back by gisvis's own reader, against GnssLogger's own RINEX, and by RTKLIB."""

import gzip
import re
import shutil
import subprocess

import numpy as np
import pandas as pd
import pytest
from pyproj import Transformer

from gisvis.errors import EmptyInputError, OutputExistsError
from gisvis.gnss.constants import C_MPS
from gisvis.gnss.readers.android import read_android
from gisvis.gnss.readers.rinex_obs import read_rinex_obs
from gisvis.gnss.rinex_writer import rinex_obs_text, write_rinex_obs

PIXEL6 = "gnss/android/measurements/pixel6.txt"
PIXEL6_RINEX = "gnss/android/rinex_obs/pixel6.23o"
GSDC22 = "gnss/google_decimeter_2022/device_gnss.csv"
NAV22 = "gnss/rinex/nav/brdc1190.21n"
TRUTH22 = (37.3958171, -122.102916, -4.488)  # ground_truth.csv at the logged epochs (static)
NEED_RTKLIB = pytest.mark.skipif(shutil.which("rnx2rtkp") is None or shutil.which("convbin") is None,
                                 reason="RTKLIB (rnx2rtkp, convbin) not installed")


def _need(shared_data, rel):
    p = shared_data / rel
    if not p.is_file():
        pytest.skip(f"{p} missing")
    return p


def gsdc_log(device_csv, dst):
    """A GnssLogger log from the Raw columns of a GSDC 2022 device_gnss.csv (exact integers)."""
    lines = device_csv.read_text().splitlines()
    hdr = lines[0].split(",")
    raw_cols = hdr[1:hdr.index("ArrivalTimeNanosSinceGpsEpoch")]
    out = ["# Version: v3.0.0.0 Platform: 11 Manufacturer: Google Model: Pixel",
           "# Raw," + ",".join(raw_cols)]
    out += ["Raw," + ",".join(ln.split(",")[1:1 + len(raw_cols)]) for ln in lines[1:]]
    dst.write_text("\n".join(out) + "\n")
    return dst


def _t100(raw):
    """Receiver time of the log rows in 100 ns units, in integer arithmetic (1.4e18 ns)."""
    t = raw["gps_time_ns"].to_numpy(np.int64)
    return (t // 1_000_000_000) * 10_000_000 + np.rint(
        ((t % 1_000_000_000) + raw["gps_time_frac_ns"].to_numpy()) / 100).astype(np.int64)


def _joined(log_path, obs_path):
    raw = read_android(log_path).raw
    back = read_rinex_obs(obs_path)
    a = raw.assign(t100=_t100(raw))
    b = back.assign(t100=back["gps_time_ns"].to_numpy(np.int64) // 100)
    return raw, back, a.merge(b, on=["t100", "sv", "signal"], suffixes=("_log", "_rnx"), validate="1:1")


def test_read_back_equals_the_log(shared_data, tmp_path):
    log = _need(shared_data, PIXEL6)
    out = write_rinex_obs(log, tmp_path / "pixel6.obs")
    raw, back, m = _joined(log, out.path)
    assert len(m) == len(raw) == len(back)  # every row, once, at its epoch
    assert out.n_epochs == raw["epoch"].nunique() and out.dropped == {}
    np.testing.assert_allclose(m["pseudorange_m_rnx"], m["pseudorange_m_log"], rtol=0, atol=5e-4)
    np.testing.assert_allclose(m["cn0_dbhz_rnx"], m["cn0_dbhz_log"], rtol=0, atol=5e-4)
    # D in Hz at 0.001: the rate to 0.001 * lambda / 2 m/s
    np.testing.assert_allclose(m["prr_mps_rnx"], m["prr_mps_log"], rtol=0, atol=0.0005 * C_MPS / 1.17645e9)
    assert set(out.obs_types) == {"G", "R", "E"}
    assert out.obs_types["G"] == ["C1C", "L1C", "D1C", "S1C", "C5Q", "L5Q", "D5Q", "S5Q"]
    # ADR state 16 (half cycle reported, not valid) on every row of this log: no phase
    assert (raw["adr_state"] & 1).sum() == 0 and back["adr_m"].isna().all()


def test_glonass_channels_equal_gnsslogger_header(shared_data, tmp_path):
    text, _ = rinex_obs_text(_need(shared_data, PIXEL6))
    ours = [ln for ln in text.splitlines() if ln[60:].strip() == "GLONASS SLOT / FRQ #"]
    theirs = [ln for ln in _need(shared_data, PIXEL6_RINEX).read_text().splitlines()
              if ln[60:].strip() == "GLONASS SLOT / FRQ #"]
    parse = (lambda lines: {s: int(k) for ln in lines for s, k in
                            re.findall(r"(R\d\d) +(-?\d+)", ln[:60])})
    assert parse(ours) == parse(theirs)


def test_pseudoranges_agree_with_gnsslogger_rinex(shared_data, tmp_path):
    """GnssLogger's own RINEX of the session has other epochs (12 s apart, ours 18 s): where one
    lies 1 s from ours, its pseudorange carried over the second with the mean Doppler rate must
    give ours, up to one receiver-clock offset per epoch and the phone's code noise."""
    out = write_rinex_obs(_need(shared_data, PIXEL6), tmp_path / "p6.obs")
    ours = read_rinex_obs(out.path)
    theirs = read_rinex_obs(_need(shared_data, PIXEL6_RINEX))
    t_theirs = np.unique(theirs["gps_time_ns"])
    res, n_ep, common = [], 0, []
    for t, g in ours.groupby("gps_time_ns"):
        k = np.argmin(np.abs(t_theirs - t))
        dt = (t - t_theirs[k]) / 1e9
        if abs(dt) > 1.5:
            continue
        n_ep += 1
        m = g.merge(theirs[theirs["gps_time_ns"] == t_theirs[k]], on=["sv", "signal"], suffixes=("", "_g"))
        pred = m["pseudorange_m_g"] + 0.5 * (m["prr_mps"] + m["prr_mps_g"]) * dt
        d = (m["pseudorange_m"] - pred).dropna().to_numpy()
        common.append(np.median(d))
        res.append(d - np.median(d))
        assert set(m["sv"]) >= set(g["sv"]) - {"R1"}  # same satellites (R1: no pseudorange there)
    r = np.abs(np.concatenate(res))
    assert n_ep >= 10 and len(r) > 300
    # measured: median 1.36 m, 95 % 11.6 m (L1 / G1 code noise over 1 s); a time-tag or ms
    # error is hundreds of metres per satellite
    assert np.median(r) < 2.5 and np.percentile(r, 95) < 15
    # one offset per epoch, the same for every satellite (measured 44-70 m = 150-230 ns): a
    # receiver-clock term the two writers tag differently, absorbed by any position solution
    assert np.abs(common).max() < 100


def test_carrier_phase_and_lli_from_a_log_with_valid_adr(shared_data, tmp_path):
    log = gsdc_log(_need(shared_data, GSDC22), tmp_path / "gnss_log.txt")
    out = write_rinex_obs(log, tmp_path / "g.obs")
    raw, _, m = _joined(log, out.path)
    assert len(m) == len(raw)
    st = m["adr_state"].to_numpy()  # the log's (RINEX has none)
    valid = (st & 1) != 0
    lam = C_MPS / m["carrier_hz_rnx"].to_numpy()
    assert valid.any()
    np.testing.assert_allclose(m["adr_m_rnx"].to_numpy()[valid], m["adr_m_log"].to_numpy()[valid],
                               rtol=0, atol=0.0005 * lam[valid].max() + 1e-9)
    assert np.isnan(m["adr_m_rnx"].to_numpy()[~valid]).all()  # no phase where the state is invalid
    # loss of lock where the log reports a reset or a cycle slip
    slip = valid & ((st & 6) != 0)
    lli = m["lli"].to_numpy()  # -1: blank
    np.testing.assert_array_equal(((lli >= 0) & ((lli & 1) == 1))[valid], slip[valid])
    assert slip.any() and not slip.all()
    assert out.obs_types["C"] == ["C2I", "L2I", "D2I", "S2I"]  # BeiDou B1I is band 2


def rtklib_conf(path, navsys=1, mask_deg=5.0):
    """rnx2rtkp single-point options; its defaults have no iono and no tropo model (heights then
    come out ~25 m high), so the broadcast Klobuchar and Saastamoinen models, as gisvis uses.
    A 5 deg mask: at 0 deg its Gauss-Newton diverges on the sample's horizon satellites."""
    path.write_text(f"pos1-posmode=single\npos1-elmask={mask_deg:g}\npos1-ionoopt=brdc\n"
                    f"pos1-tropopt=saas\npos1-navsys={navsys}\nout-timeform=tow\n")
    return path


def spp(obs, nav, work, navsys=1):
    """rnx2rtkp -> array (n, 4): GPS seconds, lat, lon, height, and the quality flags."""
    pos = work / "spp.pos"
    subprocess.run(["rnx2rtkp", "-k", str(rtklib_conf(work / "spp.conf", navsys)), "-o", str(pos),
                    str(obs), str(nav)], check=True, capture_output=True)
    rows = [ln.split() for ln in pos.read_text().splitlines() if ln.strip() and not ln.startswith("%")]
    return (np.array([[int(r[0]) * 604800 + float(r[1]), float(r[2]), float(r[3]), float(r[4])] for r in rows]),
            [r[5] for r in rows])


@NEED_RTKLIB
def test_rtklib_solves_every_constellation_of_the_sample_session(sample_dir, tmp_path):
    """The shipped simulated session (GPS, GLONASS, Galileo, BeiDou, QZSS; known truth): RTKLIB
    on our file and the session's navigation file lands on the truth."""
    d = sample_dir / "sessions" / "open_field"
    out = write_rinex_obs(d / "gnss_log.txt.gz", tmp_path / "of.obs")
    assert set(out.obs_types) == {"G", "R", "E", "C", "J"}
    nav = tmp_path / "nav.rnx"
    nav.write_bytes(gzip.decompress((d / "nav.rnx.gz").read_bytes()))
    sol, q = spp(out.path, nav, tmp_path, navsys=1 + 4 + 8 + 16 + 32)
    assert len(sol) == out.n_epochs == 300 and set(q) == {"5"}
    truth = pd.read_csv(d / "truth.csv")  # static; lat/lon columns rounded, so from its ECEF
    lon0, lat0, h0 = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(
        *(float(truth[c].mean()) for c in ("x_ecef_m", "y_ecef_m", "z_ecef_m")))
    dn = (sol[:, 1] - lat0) * 111_000.0
    de = (sol[:, 2] - lon0) * 111_000.0 * np.cos(np.radians(lat0))
    assert np.median(np.hypot(dn, de)) < 3 and np.median(np.abs(sol[:, 3] - h0)) < 5  # measured 0.5, 1.1 m


@NEED_RTKLIB
def test_rtklib_reads_the_file_and_solves_every_epoch(shared_data, tmp_path):
    """RTKLIB single-point positioning on the file and the day's GPS navigation file."""
    log = gsdc_log(_need(shared_data, GSDC22), tmp_path / "gnss_log.txt")
    nav = _need(shared_data, NAV22)
    out = write_rinex_obs(log, tmp_path / "g.obs")
    conv = tmp_path / "conv.obs"
    subprocess.run(["convbin", "-r", "rinex", "-v", "3.03", "-od", "-os", "-o", str(conv), str(out.path)],
                   check=True, capture_output=True)
    again = read_rinex_obs(conv)
    ours = read_rinex_obs(out.path)
    m = ours.merge(again, on=["gps_time_ns", "sv", "rinex_code"], suffixes=("", "_c"))
    assert len(m) == len(ours)  # RTKLIB parsed every observation back
    np.testing.assert_allclose(m["pseudorange_m_c"], m["pseudorange_m"], atol=1e-3)
    sol, q = spp(out.path, nav, tmp_path)
    assert len(sol) == out.n_epochs == 6 and set(q) == {"5"}  # Q=5: single point
    dn = (sol[:, 1] - TRUTH22[0]) * 111_000.0
    de = (sol[:, 2] - TRUTH22[1]) * 111_000.0 * np.cos(np.radians(TRUTH22[0]))
    assert np.hypot(dn, de).max() < 10  # measured 2.1-5.5 m (GPS only, phone code)
    assert np.abs(sol[:, 3] - TRUTH22[2]).max() < 15  # measured 4.2-10.2 m above


def test_outputs_checked_first_and_gzip(shared_data, tmp_path):
    log = _need(shared_data, PIXEL6)
    out = tmp_path / "x.obs"
    out.write_text("keep")
    with pytest.raises(OutputExistsError):
        write_rinex_obs(tmp_path / "no_such_log.txt", out)  # before the log is read
    assert out.read_text() == "keep"
    gz = write_rinex_obs(log, tmp_path / "x.obs.gz")
    text, _ = rinex_obs_text(log)
    body = lambda s: [ln for ln in s.splitlines() if "PGM / RUN BY / DATE" not in ln]
    assert body(gzip.decompress(gz.path.read_bytes()).decode()) == body(text)
    pd.testing.assert_frame_equal(read_rinex_obs(gz.path), read_rinex_obs(write_rinex_obs(
        log, tmp_path / "y.obs").path))


def test_filters_reach_the_reader_and_empty_is_an_error(shared_data, tmp_path):
    log = _need(shared_data, PIXEL6)
    all_rows = rinex_obs_text(log)[1].n_records
    strong = rinex_obs_text(log, min_cn0_dbhz=35.0)[1]
    raw = read_android(log).raw
    strong_sats = raw[raw["cn0_dbhz"] >= 35.0].groupby("epoch")["sv"].nunique().sum()
    assert strong.n_records == strong_sats < all_rows
    with pytest.raises(EmptyInputError):
        rinex_obs_text(log, min_cn0_dbhz=99.0)


def test_every_written_code_reads_back_as_its_signal():
    """The band digit and default attribute of each signal name that signal in the reader
    (``signal_from_rinex_code``, the independent side): e.g. BeiDou band 7 is B2I with I/Q/X
    and B2b with D/P/Z, so a B2b row must not be written as ``7I``."""
    from gisvis.gnss.rinex_writer import DEFAULT_ATTRIBUTES
    from gisvis.gnss.signals import rinex_band, signal_from_rinex_code

    for system, signals in DEFAULT_ATTRIBUTES.items():
        for signal, attr in signals.items():
            band = rinex_band(system, signal)
            assert band is not None, (system, signal)
            assert signal_from_rinex_code(system, band + attr) == signal, (system, signal)
    assert rinex_band("G", "E1") is None and rinex_band("X", "L1") is None
