"""GSDC derived tables: values against the CSV text (parsed here with the csv module), layouts, errors."""

import csv
import gzip

import numpy as np
import pytest

from gisvis.errors import EmptyInputError, InputFormatError, InputNotFoundError
from gisvis.gnss.readers.gsdc import gsdc_layout, read_gsdc

DEVICE = {
    "2022": "gnss/google_decimeter_2022/device_gnss.csv",
    "2023": "gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro/device_gnss.csv",
}
DERIVED = "gnss/google_decimeter_2021/Pixel4_derived.csv"
LETTER = {"1": "G", "3": "R", "4": "J", "5": "C", "6": "E"}
LEAP_2017_S = 18  # GPS - UTC since 2017-01-01 (both GSDC 2022 and 2023 sessions)
UNIX_GPS_MS = 315_964_800_000


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _f(text):
    return float(text) if text.strip() else np.nan


@pytest.fixture(scope="module", params=sorted(DEVICE))
def device(request, shared_data):
    p = shared_data / DEVICE[request.param]
    if not p.is_file():
        pytest.skip(f"{p} missing")
    return p


@pytest.fixture(scope="module")
def derived(shared_data):
    p = shared_data / DERIVED
    if not p.is_file():
        pytest.skip(f"{p} missing")
    return p


def test_device_gnss_rows_equal_the_csv_text(device):
    g = read_gsdc(device)
    rows = _rows(device)
    t = g.table
    assert g.layout == "device_gnss" and len(t) == len(rows) == g.n_rows_in_file
    for i, r in enumerate(rows):
        assert t["sv"].iat[i] == LETTER[r["ConstellationType"]] + str(int(float(r["Svid"])))
        gps_ns = (int(r["utcTimeMillis"]) - UNIX_GPS_MS) * 1_000_000 + LEAP_2017_S * 1_000_000_000
        assert t["gps_time_ns"].iat[i] == gps_ns
        for col, name in (("pseudorange_m", "RawPseudorangeMeters"), ("sv_x_m", "SvPositionXEcefMeters"),
                          ("sv_vz_mps", "SvVelocityZEcefMetersPerSecond"), ("iono_m", "IonosphericDelayMeters"),
                          ("tropo_m", "TroposphericDelayMeters"), ("el_deg", "SvElevationDegrees"),
                          ("az_deg", "SvAzimuthDegrees"), ("cn0_dbhz", "Cn0DbHz"),
                          ("pseudorange_sigma_m", "RawPseudorangeUncertaintyMeters")):
            np.testing.assert_equal(t[col].iat[i], _f(r[name]), err_msg=f"row {i} {col}")
        # Google's model: raw + SvClockBias - Isrb - iono - tropo; gisvis adds sv_clock_m
        if r["SvClockBiasMeters"].strip():
            assert t["sv_clock_m"].iat[i] == pytest.approx(_f(r["SvClockBiasMeters"]) - _f(r["IsrbMeters"]),
                                                           abs=1e-9)
        assert t["eph_ok"].iat[i] == (r["RawPseudorangeMeters"].strip() != ""
                                      and r["SvPositionXEcefMeters"].strip() != "")
    # epochs numbered in file order, one per utcTimeMillis
    assert t["epoch"].max() + 1 == len({r["utcTimeMillis"] for r in rows})


def test_device_gnss_google_wls_one_row_per_epoch(device):
    g = read_gsdc(device)
    first = {}
    for r in _rows(device):
        first.setdefault(int(r["utcTimeMillis"]), [float(r[f"WlsPosition{a}EcefMeters"]) for a in "XYZ"])
    w = g.google_wls
    assert w["utc_time_ms"].tolist() == sorted(first)
    np.testing.assert_array_equal(w[["x_ecef_m", "y_ecef_m", "z_ecef_m"]].to_numpy(),
                                  np.array([first[k] for k in sorted(first)]))


def test_device_gnss_signals_from_carrier_and_signal_type(device):
    t = read_gsdc(device).table
    rows = _rows(device)
    names = {"GPS_L1": "L1", "GPS_L1_CA": "L1", "GPS_L5": "L5", "GPS_L5_Q": "L5", "GAL_E1": "E1",
             "GAL_E1_C_P": "E1", "GAL_E5A": "E5a", "GAL_E5A_Q": "E5a", "GLO_G1": "G1",
             "GLO_G1_CA": "G1", "BDS_B1I": "B1I"}
    for i, r in enumerate(rows):
        if r["SignalType"] in names:
            assert t["signal"].iat[i] == names[r["SignalType"]], (i, r["SignalType"])
    glo = t["constellation"] == "R"
    # GLONASS FDMA channel from the carrier: 1602 + 0.5625 k MHz
    k = np.rint((t.loc[glo, "carrier_hz"] - 1602e6) / 0.5625e6)
    np.testing.assert_array_equal(t.loc[glo, "glo_channel"].to_numpy(), k.to_numpy())


def test_derived_2021_rows_equal_the_csv_text(derived):
    g = read_gsdc(derived)
    rows = _rows(derived)
    t = g.table
    assert g.layout == "derived_2021" and g.google_wls is None and len(t) == len(rows)
    for i, r in enumerate(rows):
        assert t["sv"].iat[i] == LETTER[r["constellationType"]] + r["svid"]
        assert t["gps_time_ns"].iat[i] == int(r["millisSinceGpsEpoch"]) * 1_000_000
        assert t["pseudorange_m"].iat[i] == float(r["rawPrM"])
        assert t["sv_clock_m"].iat[i] == pytest.approx(float(r["satClkBiasM"]) - float(r["isrbM"]), abs=1e-9)
        assert t["sv_y_m"].iat[i] == float(r["ySatPosM"])
    assert t["el_deg"].isna().all() and t["cn0_dbhz"].isna().all()  # not in the 2021 layout


def test_layout_by_content_not_by_name(device, derived, shared_data, tmp_path):
    assert gsdc_layout(device) == "device_gnss"
    assert gsdc_layout(derived) == "derived_2021"
    assert gsdc_layout(shared_data / "gnss/android/measurements/pixel6.txt") is None
    assert gsdc_layout(tmp_path / "missing.csv") is None and gsdc_layout(tmp_path) is None
    # the Raw columns alone (no satellite states) are no derived table
    lines = device.read_text().splitlines()
    hdr = lines[0].split(",")
    n = hdr.index("ArrivalTimeNanosSinceGpsEpoch")
    raw_only = tmp_path / "raw_only.csv"
    raw_only.write_text("\n".join(",".join(ln.split(",")[:n]) for ln in lines[:3]) + "\n")
    assert gsdc_layout(raw_only) is None
    renamed = tmp_path / "whatever.txt"
    renamed.write_bytes(device.read_bytes())
    assert gsdc_layout(renamed) == "device_gnss"


def test_gzip_reads_like_the_plain_file(device, tmp_path):
    gz = tmp_path / "device_gnss.csv.gz"
    gz.write_bytes(gzip.compress(device.read_bytes()))
    a, b = read_gsdc(device), read_gsdc(gz)
    assert a.table.equals(b.table) and a.google_wls.equals(b.google_wls)


def test_errors_name_the_file_the_column_and_the_line(device, tmp_path):
    with pytest.raises(InputNotFoundError):
        read_gsdc(tmp_path / "missing.csv")
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(InputFormatError, match="MessageType,utcTimeMillis"):
        read_gsdc(other)
    lines = device.read_text().splitlines()
    hdr = lines[0].split(",")
    # a needed column missing
    j = hdr.index("SvClockBiasMeters")
    cut = tmp_path / "no_clock.csv"
    cut.write_text("\n".join(",".join(f for k, f in enumerate(ln.split(",")) if k != j)
                             for ln in lines) + "\n")
    with pytest.raises(InputFormatError, match="SvClockBiasMeters"):
        read_gsdc(cut)
    # a field that is no number: the message names the line
    bad = lines.copy()
    f = bad[3].split(",")
    f[hdr.index("RawPseudorangeMeters")] = "abc"
    bad[3] = ",".join(f)
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(bad) + "\n")
    with pytest.raises(InputFormatError, match=r"bad.csv:4: RawPseudorangeMeters"):
        read_gsdc(p)
    head = tmp_path / "header_only.csv"
    head.write_text(lines[0] + "\n")
    with pytest.raises(EmptyInputError):
        read_gsdc(head)
