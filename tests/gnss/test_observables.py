"""compute_observables end to end against Google's own derived values, files, bad input.

Log + navigation pairs in the shared data (checked): GSDC 2023 pixel7pro
(2023-09-07), pixel6.txt (2023-11-07) and Pixel4_GnssLog.txt (2020-05-14,
day 135) have no broadcast file of their day (brdc1360.20n is day 136 and
holds one GPS record).  The one matching pair is GSDC 2022 ``device_gnss.csv``
(2021-04-29) with ``brdc1190.21n``: its first 25 columns are the GnssLogger
``Raw`` fields, so a GnssLogger log is written from them and run through the
whole pipeline; the truth is Google's per-row satellite position, velocity,
clock, iono delay, elevation and azimuth of the same rows.
"""

import gzip
import json

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import (EphemerisError, InputFormatError, OutputExistsError, ParameterError)
from gisvis.gnss.readers.android import read_android
from gisvis.gnss.geometry import add_sv_states, geodetic_to_ecef, sagnac_rotate
from gisvis.gnss.readers.nav import read_nav
from gisvis.gnss.observables import (GEOMETRY_COLUMNS, _product_names, compute_observables,
                                     read_observables, write_observables)
from gisvis.provenance import file_sha256

C = 299_792_458.0
GT_LLH = (37.3958171, -122.102916, -4.488)  # GSDC 2022 ground_truth.csv (static)


def write_gsdc_log(device_csv, dst, extra_lines=()):
    """A GnssLogger log from the Raw columns of a GSDC 2022 device_gnss.csv."""
    lines = device_csv.read_text().splitlines()
    hdr = lines[0].split(",")
    raw_cols = hdr[1:hdr.index("ArrivalTimeNanosSinceGpsEpoch")]
    out = ["# Version: v3.0.0.0 Platform: 11 Manufacturer: Google Model: Pixel",
           "# Raw," + ",".join(raw_cols), *extra_lines]
    out += ["Raw," + ",".join(ln.split(",")[1:1 + len(raw_cols)]) for ln in lines[1:]]
    dst.write_text("\n".join(out) + "\n")
    return dst


@pytest.fixture(scope="module")
def gnss_dir(shared_data):
    d = shared_data / "gnss"
    if not (d / "google_decimeter_2022" / "device_gnss.csv").is_file():
        pytest.skip(f"{d}/google_decimeter_2022 missing")
    return d


@pytest.fixture(scope="module")
def nav_path(gnss_dir):
    return gnss_dir / "rinex" / "nav" / "brdc1190.21n"


@pytest.fixture(scope="module")
def gsdc_log(gnss_dir, tmp_path_factory):
    return write_gsdc_log(gnss_dir / "google_decimeter_2022" / "device_gnss.csv",
                          tmp_path_factory.mktemp("gsdc") / "gnss_log.txt")


@pytest.fixture(scope="module")
def google(gnss_dir):
    d = pd.read_csv(gnss_dir / "google_decimeter_2022" / "device_gnss.csv")
    d["sv"] = np.array(["", "G", "S", "R", "J", "C", "E"])[d.ConstellationType] + d.Svid.astype(str)
    return d


@pytest.fixture(scope="module")
def obs_auto(gsdc_log, nav_path):
    return compute_observables(gsdc_log, nav=nav_path)


def test_end_to_end_matches_google_derived(obs_auto, google):
    """States, clock, iono, el/az of every GPS row agree with Google's values.

    Measured: position 2e-7 m (after undoing the Sagnac rotation: Google gives
    the transmit-time frame), velocity 8e-4 m/s, clock 1e-6 m, iono 1e-4 m,
    el 3e-4 deg, az 1.5e-3 deg.  Google's troposphere is 3-5 % larger (another
    zenith model, see test_geometry), bounded to 6 %.
    """
    o = obs_auto
    t = o.table
    m = t.merge(google, left_on=["utc_time_ms", "sv", "carrier_hz"],
                right_on=["utcTimeMillis", "sv", "CarrierFrequencyHz"], how="inner")
    assert len(m) == len(t)
    g = m[m.eph_ok]
    assert len(g) == (t.constellation == "G").sum() == 60  # every GPS row kept, brdc is GPS only
    pos = g[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    tau = np.linalg.norm(pos - o.receiver_ecef, axis=1) / C
    gpos = g[["SvPositionXEcefMeters", "SvPositionYEcefMeters", "SvPositionZEcefMeters"]].to_numpy()
    assert np.linalg.norm(sagnac_rotate(pos, -tau) - gpos, axis=1).max() < 1e-3
    vel = sagnac_rotate(g[["sv_vx_mps", "sv_vy_mps", "sv_vz_mps"]].to_numpy(), -tau)
    gvel = g[["SvVelocityXEcefMetersPerSecond", "SvVelocityYEcefMetersPerSecond",
              "SvVelocityZEcefMetersPerSecond"]].to_numpy()
    assert np.abs(vel - gvel).max() < 0.01
    assert np.abs(g.sv_clock_m - g.SvClockBiasMeters).max() < 1e-3
    assert np.abs(g.iono_m - g.IonosphericDelayMeters).max() < 0.005
    assert np.abs(g.el_deg - g.SvElevationDegrees).max() < 0.01
    assert np.abs((g.az_deg - g.SvAzimuthDegrees + 180) % 360 - 180).max() < 0.01
    assert np.all(np.abs(g.TroposphericDelayMeters / g.tropo_m - 1) < 0.06)
    # Pseudoranges equal Google's up to one receiver-clock offset per epoch.
    d = (m.pseudorange_m - m.RawPseudorangeMeters).groupby(m.utc_time_ms)
    assert (d.max() - d.min()).max() < 1e-3
    # Rows without ephemeris carry no geometry at all.
    bad = t[~t.eph_ok]
    assert bad[[c for c in GEOMETRY_COLUMNS if c != "eph_ok"]].isna().all().all()


def test_auto_receiver_wls_and_ephemeris_report(obs_auto, google):
    o = obs_auto
    assert o.receiver_source.startswith("wls median")  # the log has no Fix lines
    assert o.fix is None
    gt = np.array(geodetic_to_ecef(*GT_LLH))
    assert np.linalg.norm(o.receiver_ecef - gt) < 15.0  # measured 7.5 m (Google's WLS: 5.8 m)
    rep = o.ephemeris_report.set_index("sv")
    t = o.table
    # Every non-GPS satellite lacks an ephemeris (GPS-only file), every GPS one has it.
    non_gps = sorted(set(t.sv[t.constellation != "G"]))
    assert sorted(rep.index[rep.n_rows_missing > 0]) == non_gps
    assert (rep.loc[non_gps, "reason"] == "no record for the satellite").all()
    assert (rep.loc[non_gps, "n_rows_missing"] == rep.loc[non_gps, "n_rows"]).all()
    counts = t.groupby("sv").size()
    assert (rep["n_rows"] == counts.loc[rep.index]).all()
    s = o.ephemeris_summary()
    assert s["n_rows_missing"] == int((t.constellation != "G").sum())
    assert s["n_epochs"] == google.utcTimeMillis.nunique() == 6
    assert s["n_epochs_missing"] == 0 and s["n_epochs_partial"] == 6
    assert s["n_sv_missing"] == len(non_gps)
    assert rep.index[0] == "G2"  # GPS first, then GLONASS, QZSS, BeiDou, Galileo
    assert o.filter_report.set_index("reason").loc["state: no code lock", "count"] == 68


def test_receiver_from_fix_lines_given_and_none(gnss_dir, nav_path, tmp_path):
    fixes = ["# Fix,Provider,LatitudeDegrees,LongitudeDegrees,AltitudeMeters,SpeedMps,AccuracyMeters,"
             "BearingDegrees,UnixTimeMillis",
             "Fix,GPS,37.3958,-122.1029,-4.0,0,3,0,1619735725999",
             "Fix,GPS,37.3960,-122.1031,-6.0,0,3,0,1619735726999",
             "Fix,NLP,37.5,-122.5,10.0,0,50,0,1619735726999"]  # ignored: GPS preferred
    log = write_gsdc_log(gnss_dir / "google_decimeter_2022" / "device_gnss.csv", tmp_path / "f.txt", fixes)
    o = compute_observables(log, nav=[nav_path])
    truth = np.mean(np.array([geodetic_to_ecef(37.3958, -122.1029, -4.0),
                              geodetic_to_ecef(37.3960, -122.1031, -6.0)]), axis=0)
    np.testing.assert_allclose(o.receiver_ecef, truth, atol=1e-6)
    assert o.receiver_source == "fix mean (GPS, n=2)"
    # the log's Fix table travels with the observables (for run_position's initial="fix")
    assert list(o.fix["provider"]) == ["GPS", "GPS", "NLP"]
    np.testing.assert_allclose(o.fix["lat_deg"].to_numpy(float), [37.3958, 37.3960, 37.5])

    given = compute_observables(log, nav=nav_path, receiver=tuple(truth))
    np.testing.assert_allclose(given.table.el_deg, o.table.el_deg, atol=1e-9, equal_nan=True)
    assert given.receiver_source == "given"

    none = compute_observables(log, nav=nav_path, receiver=None)
    t = none.table
    assert none.receiver_ecef is None
    assert t.el_deg.isna().all() and t.iono_m.isna().all() and t.tropo_m.isna().all()
    # Satellite states without receiver differ only by the pseudorange-based Sagnac (< 1 m).
    ok = t.eph_ok.to_numpy()
    d = np.linalg.norm(t.loc[ok, ["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
                       - o.table.loc[ok, ["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy(), axis=1)
    assert d.max() < 1.0
    for bad in ((37.39, -122.1, -4.0), (1.0, 2.0), "somewhere"):
        with pytest.raises(ParameterError):
            compute_observables(log, nav=nav_path, receiver=bad)
    with pytest.raises(ParameterError, match="nav="):
        compute_observables(log)


def test_no_matching_ephemeris_raises_clear_error(gnss_dir, nav_path):
    for log in (gnss_dir / "android" / "measurements" / "pixel6.txt",
                gnss_dir / "android" / "rinex_obs" / "pixel6.23o"):
        with pytest.raises(EphemerisError) as e:
            compute_observables(log, nav=nav_path)
        msg = str(e.value)
        assert log.name in msg and nav_path.name in msg
        assert "2023-11-07 23:4" in msg and "2021-04-29" in msg and "2021-04-30" in msg


def test_content_sniffing_not_extension(gnss_dir, nav_path, tmp_path):
    src = gnss_dir / "android" / "rinex_obs" / "pixel6.23o"
    odd = tmp_path / "rinex_named.txt"
    odd.write_bytes(src.read_bytes())
    with pytest.raises(EphemerisError, match="2023-11-07"):  # read as RINEX despite .txt
        compute_observables(odd, nav=nav_path)
    junk = tmp_path / "junk.dat"
    junk.write_text("hello\nworld\n")
    with pytest.raises(InputFormatError):
        compute_observables(junk, nav=nav_path)


def test_product_names_are_the_canonical_names():
    got = _product_names(["G", "J", "S", "R", "R", "E", "C", "G"], [5, 193, 131, 7, 93, 21, 16, -1])
    # GLONASS frequency-channel svid (slot unknown) and a missing svid match no product
    assert got.tolist() == ["G5", "J193", "S131", "R7", "", "E21", "C16", ""]


def test_read_android_then_add_sv_states_directly(gsdc_log, nav_path, google):
    """No name conversion between the log reader and the ephemeris: read_android's "G5"
    finds read_nav's records, and the states agree with Google's derived values."""
    log = read_android(gsdc_log)
    nav = read_nav(nav_path)
    assert set(nav.svs) & set(log.raw.sv)  # the same spelling on both sides
    rx = np.array(geodetic_to_ecef(*GT_LLH))
    obs = add_sv_states(log.raw, nav=nav, receiver_ecef=rx)
    gps = (obs.constellation == "G").to_numpy()
    assert obs.eph_ok.to_numpy()[gps].all() and gps.sum() == 60
    assert not obs.eph_ok.to_numpy()[~gps].any()  # brdc1190.21n is GPS only
    m = obs[gps].merge(google, left_on=["utc_time_ms", "sv", "carrier_hz"],
                       right_on=["utcTimeMillis", "sv", "CarrierFrequencyHz"], how="inner")
    assert len(m) == 60
    pos = m[["sv_x_m", "sv_y_m", "sv_z_m"]].to_numpy()
    tau = np.linalg.norm(pos - rx, axis=1) / C
    gpos = m[["SvPositionXEcefMeters", "SvPositionYEcefMeters", "SvPositionZEcefMeters"]].to_numpy()
    assert np.linalg.norm(sagnac_rotate(pos, -tau) - gpos, axis=1).max() < 1e-3
    assert np.abs(m.sv_clock_m - m.SvClockBiasMeters).max() < 1e-3
    # RINEX spelling of the same satellites gives the same states (normalised at the entry)
    rin = add_sv_states(log.raw.assign(sv=[f"{s[0]}{int(s[1:]):02d}" for s in log.raw.sv]), nav=nav,
                        receiver_ecef=rx)
    np.testing.assert_array_equal(rin.sv_x_m.to_numpy(), obs.sv_x_m.to_numpy())


def test_gzip_log_reads_like_the_plain_one(gsdc_log, nav_path, obs_auto, tmp_path):
    gz = tmp_path / "gnss_log.txt.gz"
    gz.write_bytes(gzip.compress(gsdc_log.read_bytes()))
    pd.testing.assert_frame_equal(read_android(gz).raw, read_android(gsdc_log).raw)
    o = compute_observables(gz, nav=nav_path)  # content sniffing sees through gzip
    pd.testing.assert_frame_equal(o.table, obs_auto.table)
    odd = tmp_path / "renamed.bin"  # compression and format by content, not by name
    odd.write_bytes(gz.read_bytes())
    assert len(compute_observables(odd, nav=nav_path).table) == len(obs_auto.table)


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_write_read_round_trip_with_provenance(obs_auto, nav_path, gsdc_log, tmp_path, ext):
    if ext == ".parquet":
        pytest.importorskip("pyarrow")
    p = tmp_path / f"obs{ext}"
    write_observables(obs_auto, p)
    back = read_observables(p)
    assert back["gps_time_ns"].dtype == np.int64
    pd.testing.assert_frame_equal(back, obs_auto.table, check_dtype=True)
    rec = back.attrs["provenance"]
    hashes = {i["name"]: i["sha256"] for i in rec["inputs"]}
    assert hashes == {gsdc_log.name: file_sha256(gsdc_log), nav_path.name: file_sha256(nav_path)}
    assert rec["receiver_ecef_m"] == pytest.approx(list(obs_auto.receiver_ecef))
    assert rec["ephemeris_summary"] == obs_auto.ephemeris_summary()
    if ext == ".csv":
        side = json.loads((tmp_path / "obs.csv.json").read_text())
        assert side["software"].startswith("gisvis ") and side["params"]["receiver"] == "auto"
    before = p.read_bytes()
    with pytest.raises(OutputExistsError):
        write_observables(obs_auto, p)
    assert p.read_bytes() == before
    write_observables(obs_auto, p, overwrite=True)
    assert sorted(x.name for x in tmp_path.iterdir()) == sorted(
        ["obs.csv", "obs.csv.json"] if ext == ".csv" else ["obs.parquet"])


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_read_observables_gzip(obs_auto, tmp_path, ext):
    if ext == ".parquet":
        pytest.importorskip("pyarrow")
    p = write_observables(obs_auto, tmp_path / f"obs{ext}")
    gz = tmp_path / f"obs{ext}.gz"
    gz.write_bytes(gzip.compress(p.read_bytes()))
    gz_back = read_observables(gz)
    # (.csv: the sidecar of the plain name serves the compressed copy and restores the dtypes)
    assert gz_back.attrs["provenance"]["format"] == "gisvis-observables"
    pd.testing.assert_frame_equal(gz_back, obs_auto.table, check_dtype=True)


def test_csv_round_trip_keep_invalid_text_and_bool_columns(gsdc_log, nav_path, tmp_path):
    o = compute_observables(gsdc_log, nav=nav_path, keep_invalid=True)
    t = o.table
    assert (~t.valid).sum() == 68 and (t.reject_reason == "").sum() == t.valid.sum()
    assert not t.loc[~t.valid, "eph_ok"].any()
    # Rejected rows are not counted as missing ephemerides.
    assert o.ephemeris_summary()["n_rows"] == int(t.valid.sum())
    write_observables(o, tmp_path / "o.csv")
    pd.testing.assert_frame_equal(read_observables(tmp_path / "o.csv"), t, check_dtype=True)


def test_precise_orbits_agree_with_broadcast_and_clock_gaps_flagged(gnss_dir):
    """SP3 path on a measurement DataFrame (2023-03-14, the day of the mixed broadcast file).

    Truth: the broadcast orbits of the same day, an independent product.  Measured
    1.4 m (G01) and 0.8 m (E02): antenna phase centre (broadcast) vs centre of mass
    (IGS), plus broadcast error.  The shared SP3 is cut to 3 epochs and its CLK to
    one, so satellites with a gap are flagged, and with that CLK no row has a clock.
    """
    nav = gnss_dir / "rinex" / "nav" / "BRDM00DLR_S_20230730000_01D_MN.rnx"
    sp3 = gnss_dir / "sp3" / "COD0OPSRAP_20230730000_01D_05M_ORB.SP3"
    clk = gnss_dir / "clk" / "COD0OPSRAP_20230730000_01D_30S_CLK.CLK"
    const, svid = ["G", "G", "E", "E", "R", "J"], [1, 2, 1, 2, 1, 194]
    tab = pd.DataFrame({"gps_time_ns": np.int64(1_362_787_800_070_000_000),
                        "sv": [f"{c}{s}" for c, s in zip(const, svid)], "constellation": const,
                        "svid": svid, "pseudorange_m": 0.07 * C, "carrier_hz": 1575.42e6})
    rx = geodetic_to_ecef(52.0, 4.36, 40.0)
    a = compute_observables(tab, nav=nav, receiver=rx).table
    o = compute_observables(tab, nav=nav, sp3=sp3, receiver=rx)
    b = o.table
    assert a.eph_ok.all() and b.eph_ok.tolist() == [True, False, False, True, False, False]
    p = ["sv_x_m", "sv_y_m", "sv_z_m"]
    d = np.linalg.norm(a.loc[b.eph_ok, p].to_numpy() - b.loc[b.eph_ok, p].to_numpy(), axis=1)
    assert d.max() < 3.0
    assert np.abs(a.el_deg[b.eph_ok] - b.el_deg[b.eph_ok]).max() < 1e-5
    assert np.isfinite(b.iono_m[0])  # nav still serves the ionosphere
    rep = o.ephemeris_report.set_index("sv")
    assert rep.loc["J194", "reason"] == "no record for the satellite"
    assert rep.loc["R1", "reason"] == "orbit but no clock"
    with pytest.raises(EphemerisError, match="no clock value"):
        compute_observables(tab, sp3=sp3, clk=clk, receiver=rx)
    with pytest.raises(ParameterError, match="clk= needs sp3="):
        compute_observables(tab, nav=nav, clk=clk)
