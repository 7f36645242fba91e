"""Android GnssLogger reader: real logs, Google's own pseudoranges, synthetic edge cases."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import EmptyInputError, InputFormatError, InputNotFoundError
from gisvis.gnss.readers.android import C_MPS, FILTER_REASONS, read_android
from gisvis.gnss.signals import signal_from_carrier, sv_names

GSDC23 = "gnss/google_decimeter_2023/2023-09-07-18-59-us-ca/pixel7pro"
PIXEL6 = "gnss/android/measurements/pixel6.txt"

# 2016 GnssLogger v1.4 header (ElapsedRealtimeMillis, no utcTimeMillis/AgcDb/...).
V14_RAW = ("Raw,ElapsedRealtimeMillis,TimeNanos,LeapSecond,TimeUncertaintyNanos,FullBiasNanos,"
           "BiasNanos,BiasUncertaintyNanos,DriftNanosPerSecond,DriftUncertaintyNanosPerSecond,"
           "HardwareClockDiscontinuityCount,Svid,TimeOffsetNanos,State,ReceivedSvTimeNanos,"
           "ReceivedSvTimeUncertaintyNanos,Cn0DbHz,PseudorangeRateMetersPerSecond,"
           "PseudorangeRateUncertaintyMetersPerSecond,AccumulatedDeltaRangeState,"
           "AccumulatedDeltaRangeMeters,AccumulatedDeltaRangeUncertaintyMeters,CarrierFrequencyHz,"
           "CarrierCycles,CarrierPhase,CarrierPhaseUncertainty,MultipathIndicator,SnrInDb,"
           "ConstellationType")
V14_FIX = "Fix,Provider,Latitude,Longitude,Altitude,Speed,Accuracy,(UTC)TimeInMs"


def _lines(p):
    return Path(p).read_text().replace("\r\n", "\n").split("\n")


def _header_of(lines, tag):
    return next(ln[1:].strip() for ln in lines if ln.startswith(f"# {tag},")).split(",")


def _edit_raw(lines, k, **fields):
    """Return ``lines`` with the k-th Raw line's named fields replaced."""
    names = _header_of(lines, "Raw")
    out, seen = list(lines), -1
    for i, ln in enumerate(lines):
        if ln.startswith("Raw,"):
            seen += 1
            if seen == k:
                vals = ln.split(",")
                for n, v in fields.items():
                    vals[names.index(n)] = str(v)
                out[i] = ",".join(vals)
                return out, i + 1
    raise IndexError(k)


def _write(tmp_path, lines, name="log.txt"):
    p = tmp_path / name
    p.write_text("\n".join(lines))
    return p


@pytest.fixture(scope="module")
def pixel6(shared_data):
    return read_android(shared_data / PIXEL6)


# --------------------------------------------------------------------------- real data


def test_pixel6_glonass_ranges_plausible_across_day_wrap(shared_data, pixel6):
    raw = pixel6.raw
    glo = raw[raw.constellation == "R"]
    assert len(glo) == 186
    assert glo.pseudorange_m.between(19.0e6, 26.0e6).all()
    # The session is in the wrap regime: GPS time-of-day + 3 h - 18 s is past 86400 s,
    # so a reader that does not reduce GLONASST modulo a day is off by exactly one day.
    tod_s = (glo.gps_time_ns.to_numpy() % (86400 * 10**9)) / 1e9
    assert (tod_s + 3 * 3600 - 18 > 86400).all()
    # Independent check: the received GLONASS time of day sits ~3 h after the GPS
    # receive time of day (mod 1 day), minus ~70 ms travel time.
    rx_glo = (tod_s + 3 * 3600 - 18) % 86400
    travel = rx_glo - glo.received_sv_time_ns.to_numpy() / 1e9
    np.testing.assert_allclose(travel * C_MPS, glo.pseudorange_m, atol=1e-3)


def test_pixel6_every_constellation_plausible(pixel6):
    raw = pixel6.raw
    assert set(raw.constellation) == {"G", "R", "E"}
    assert set(raw.signal) == {"L1", "L5", "G1", "E1", "E5a"}
    assert raw.pseudorange_m.between(19.0e6, 30.0e6).all()
    assert raw.gps_time_ns.dtype == np.int64 and raw.received_sv_time_ns.dtype == np.int64
    # Counted filters account for every Raw record.
    rep = pixel6.filter_report
    assert rep["count"].sum() + len(raw) == pixel6.record_counts["Raw"] == 930
    assert pixel6.record_counts["UncalAccel"] == 10 and pixel6.record_counts["Fix"] == 243
    assert pixel6.header_version == "v3.0.6.4"


def test_gps_time_exact_int64(shared_data, pixel6):
    """gps_time_ns equals TimeNanos - FullBiasNanos - BiasNanos done with Python ints."""
    lines = _lines(shared_data / PIXEL6)
    names = _header_of(lines, "Raw")
    first = next(ln for ln in lines if ln.startswith("Raw,")).split(",")
    tn, fb = int(first[names.index("TimeNanos")]), int(first[names.index("FullBiasNanos")])
    b = float(first[names.index("BiasNanos")])
    r0 = pixel6.raw.iloc[0]
    assert int(r0.gps_time_ns) == tn - fb - round(b)
    assert r0.gps_time_frac_ns == pytest.approx(round(b) - b)
    # float64 would have lost the last ~3 digits of this 19-digit number
    assert int(float(tn - fb)) != tn - fb or (tn - fb) % 256 == 0


def test_gsdc2023_matches_google_raw_pseudoranges(shared_data):
    """Ours vs Google's RawPseudorangeMeters, row for row, up to one clock offset per epoch."""
    d = shared_data / GSDC23
    log = read_android(d / "gnss_log.txt")
    ours = log.raw
    g = pd.read_csv(d / "device_gnss.csv")
    g = g[g.RawPseudorangeMeters.notna()]
    sig = {"GPS_L1_CA": "L1", "GPS_L5_Q": "L5", "GAL_E1_C_P": "E1", "GAL_E5A_Q": "E5a",
           "GLO_G1_CA": "G1"}
    g = g.assign(signal=g.SignalType.map(sig),
                 constellation=g.ConstellationType.map({1: "G", 3: "R", 6: "E"}))
    assert g.signal.notna().all()
    # Held-bias pseudoranges (Google holds one FullBiasNanos for the session).
    fb0 = int(ours.full_bias_ns.iloc[0])
    ours = ours.assign(pr_held=ours.pseudorange_m
                       + (ours.full_bias_ns - fb0).to_numpy(dtype=np.float64) * C_MPS * 1e-9)
    m = g.merge(ours, left_on=["utcTimeMillis", "Svid", "constellation", "signal"],
                right_on=["utc_time_ms", "svid", "constellation", "signal"], how="left")
    assert m.pseudorange_m.notna().all(), "a Google pseudorange we rejected"
    assert set(m.constellation) == {"G", "R", "E"}
    diff = m.pseudorange_m - m.RawPseudorangeMeters
    res = diff - diff.groupby(m.epoch).transform("median")
    assert res.abs().max() <= 1e-3
    for c in "GRE":
        assert res[m.constellation == c].abs().max() <= 1e-3
    held = m.pr_held - m.RawPseudorangeMeters
    # With the first epoch's FullBiasNanos held, one offset is left for the whole
    # session: Google's held bias is 62 ns away from the trimmed log's first epoch.
    assert held.max() - held.min() <= 1e-3
    print(f"held FullBias offset (ours - Google): {held.median():.4f} m "
          f"= {held.median() / C_MPS * 1e9:.3f} ns; max |res| {res.abs().max():.2e} m")
    assert held.median() == pytest.approx(-62 * C_MPS * 1e-9, abs=1e-3)


def test_pixel4_v2_log_skip_bad_line(shared_data):
    p = shared_data / "gnss/google_decimeter_2021/Pixel4_GnssLog.txt"
    with pytest.raises(InputFormatError, match=r"Pixel4_GnssLog.txt:88: field AltitudeMeters"):
        read_android(p)
    log = read_android(p, on_bad_lines="skip")
    assert [ln for ln, _ in log.bad_lines] == [88]
    assert log.header_version == "v2.0.4.2"
    assert len(log.raw) == 29 and log.raw.pseudorange_m.between(19e6, 27e6).all()
    assert len(log.fix) == 4 and set(log.fix.columns) >= {"provider", "lat_deg", "utc_time_ms"}
    st = log.status
    assert len(st) == 14 and st.el_deg.between(0, 90).all() and st.used_in_fix.dtype == bool
    assert "agc_db" in log.raw


def test_filter_test_reasons(shared_data):
    """filter_test.txt: 30 Raw rows, each corrupted on purpose; reasons read off the file."""
    log = read_android(shared_data / "gnss/android/measurements/filter_test.txt",
                       keep_invalid=True, max_bias_sigma_ns=40.0)
    raw = log.raw
    assert len(raw) == 30 and not raw.valid.any()
    rep = log.filter_report.set_index("reason")
    assert rep["count"].sum() == 30
    # FullBiasNanos written as -1.38343575091027E+018 (spreadsheet) is never rounded in.
    assert rep.loc["integer field not exact (float notation or out of int64 range)", "count"] == 27
    assert raw.pseudorange_m.isna().sum() >= 27
    assert rep.loc["missing TimeNanos", "count"] == 1
    assert rep.loc["unknown constellation", "count"] == 1  # ConstellationType 0
    # FullBiasNanos 0 gives a receiver time in 1980
    assert rep.loc["implausible GPS time (FullBiasNanos)", "count"] == 1
    assert rep.loc["BiasUncertaintyNanos too large", "n_failing"] == 1  # 41 ns > 40 ns
    assert rep.loc["TimeOffsetNanos too large", "n_failing"] == 1  # -1e20
    assert rep.loc["ReceivedSvTimeUncertaintyNanos too large", "n_failing"] == 1  # 1e9 ns
    assert rep.loc["state: no code lock", "n_failing"] == 4  # State 0 and three 16384
    assert list(log.filter_report.reason) == ["malformed line (skipped)", *FILTER_REASONS]


# --------------------------------------------------------------------------- v1.4 layout


def _to_v14(lines):
    names3 = _header_of(lines, "Raw")
    names14 = V14_RAW.split(",")
    fix3 = _header_of(lines, "Fix")
    fix_map = ["Fix", "Provider", "LatitudeDegrees", "LongitudeDegrees", "AltitudeMeters",
               "SpeedMps", "AccuracyMeters", "UnixTimeMillis"]
    out = ["#", "# Header Description:", "#", "# Version: 1.4.0.0, Platform: N", "#",
           "# " + V14_RAW, "#", "# " + V14_FIX, "#"]
    for ln in lines:
        if ln.startswith("Raw,"):
            v = dict(zip(names3, ln.split(",")))
            v["ElapsedRealtimeMillis"] = str(int(v["utcTimeMillis"]) - 1_699_000_000_000)
            out.append(",".join(v[n] for n in names14))
        elif ln.startswith("Fix,"):
            v = dict(zip(fix3, ln.split(",")))
            out.append(",".join(v[n] for n in fix_map))
    return out


def test_v14_header_same_pseudoranges(shared_data, tmp_path, pixel6):
    p = _write(tmp_path, _to_v14(_lines(shared_data / PIXEL6)))
    log = read_android(p)
    assert log.header_version == "1.4.0.0"
    assert "utc_time_ms" not in log.raw and "elapsed_realtime_ms" in log.raw
    assert "agc_db" not in log.raw
    np.testing.assert_array_equal(log.raw.pseudorange_m.to_numpy(), pixel6.raw.pseudorange_m)
    np.testing.assert_array_equal(log.raw.sv, pixel6.raw.sv)
    assert len(log.fix) == 243
    np.testing.assert_allclose(log.fix.lat_deg, pixel6.fix.lat_deg)
    np.testing.assert_array_equal(log.fix.utc_time_ms, pixel6.fix.utc_time_ms)


def test_header_driven_column_order(shared_data, tmp_path, pixel6):
    """Columns in another order (reversed) give the same table: names, not positions."""
    lines = _lines(shared_data / PIXEL6)
    names = _header_of(lines, "Raw")
    perm = [0] + list(range(len(names) - 1, 0, -1))
    out = []
    for ln in lines:
        if ln.startswith("# Raw,"):
            out.append("# " + ",".join(names[i] for i in perm))
        elif ln.startswith("Raw,"):
            v = ln.split(",")
            out.append(",".join(v[i] for i in perm))
        else:
            out.append(ln)
    log = read_android(_write(tmp_path, out))
    pd.testing.assert_series_equal(log.raw.pseudorange_m, pixel6.raw.pseudorange_m)


# --------------------------------------------------------------------------- synthetic


def _glonass_line_at_midnight(lines, t_rx_tod_ns, travel_ns):
    """Rewrite the first GLONASS Raw line so that GLONASST(rx) = t_rx_tod_ns (+ days)."""
    names = _header_of(lines, "Raw")
    k = next(i for i, ln in enumerate([x for x in lines if x.startswith("Raw,")])
             if ln.split(",")[names.index("ConstellationType")] == "3")
    raw_k = [x for x in lines if x.startswith("Raw,")][k].split(",")
    tn, fb = int(raw_k[names.index("TimeNanos")]), int(raw_k[names.index("FullBiasNanos")])
    day = 86400 * 10**9
    gps = tn - fb
    glot = gps - 18 * 10**9 + 3 * 3600 * 10**9
    # shift FullBiasNanos so that the GLONASS time of day becomes t_rx_tod_ns
    fb_new = fb + (glot % day) - t_rx_tod_ns
    rsv = (t_rx_tod_ns - travel_ns) % day
    return _edit_raw(lines, k, FullBiasNanos=fb_new, BiasNanos="0.0", TimeOffsetNanos="0.0",
                     ReceivedSvTimeNanos=rsv, ReceivedSvTimeUncertaintyNanos=10)[0], k


@pytest.mark.parametrize("t_rx_tod_ns, travel_ns", [
    (30_000_000, 70_000_000),            # rx just after midnight, tx just before
    (86_400 * 10**9 - 5_000_000, 66_666_667),  # both before midnight
    (100_000_000, 64_000_000),           # both after
])
def test_glonass_day_wrap_synthetic(shared_data, tmp_path, t_rx_tod_ns, travel_ns):
    lines, k = _glonass_line_at_midnight(_lines(shared_data / PIXEL6), t_rx_tod_ns, travel_ns)
    log = read_android(_write(tmp_path, lines), keep_invalid=True)
    row = log.raw.iloc[k]
    assert row.constellation == "R"
    assert row.pseudorange_m == pytest.approx(travel_ns * 1e-9 * C_MPS, abs=1e-6)
    assert row.valid


@pytest.mark.parametrize("ctype, state, reason", [
    (1, 16384, "state: no code lock"),                      # GPS TOW known, no code lock
    (1, 1 | 2 | 4, "state: time of week/day not known"),    # GPS subframe sync only (6 s)
    (1, 1 | 8 | 16, "state: millisecond ambiguity"),
    (6, 1024 | 2048 | 4096, "state: time of week/day not known"),  # Galileo page sync (2 s)
    (6, 1024 | 16384, ""),                                  # Galileo E1BC lock + TOW known
    (3, 1 | 64, "state: time of week/day not known"),       # GLONASS string sync only
    (3, 1 | 32768, ""),                                     # GLONASS TOD known
    (3, 1 | 8, "state: time of week/day not known"),        # GPS TOW bit means nothing for GLO
    (5, 1 | 256 | 512, "state: time of week/day not known"),  # BeiDou D2 subframe only
    (9, 1 | 16384, "unknown constellation"),
])
def test_state_table(shared_data, tmp_path, ctype, state, reason):
    lines = _lines(shared_data / PIXEL6)
    lines, _ = _edit_raw(lines, 0, ConstellationType=ctype, State=state)
    row = read_android(_write(tmp_path, lines), keep_invalid=True).raw.iloc[0]
    if reason:
        assert row.reject_reason == reason and not row.valid
    else:
        # state accepted; a GPS row relabelled as another system may still fail the
        # range check (its ReceivedSvTimeNanos is a GPS time of week)
        assert row.reject_reason in ("", "implausible pseudorange")


def test_sigma_threshold_configurable(shared_data):
    p = shared_data / PIXEL6
    strict = read_android(p, max_sv_time_sigma_ns=20.0)
    rep = strict.filter_report.set_index("reason")
    n = rep.loc["ReceivedSvTimeUncertaintyNanos too large", "count"]
    assert n > 0 and len(strict.raw) + rep["count"].sum() == 930


def test_truncated_line_names_file_and_line(shared_data, tmp_path):
    lines = _lines(shared_data / PIXEL6)
    i = next(k for k, ln in enumerate(lines) if ln.startswith("Raw,")) + 5
    lines[i] = ",".join(lines[i].split(",")[:-3])
    p = _write(tmp_path, lines)
    with pytest.raises(InputFormatError, match=rf"log.txt:{i + 1}: Raw line has 34 fields"):
        read_android(p)
    log = read_android(p, on_bad_lines="skip")
    assert log.filter_report.iloc[0]["count"] == 1 and log.bad_lines[0][0] == i + 1


@pytest.mark.parametrize("field, value", [("Cn0DbHz", "28.9x"), ("FullBiasNanos", "-13834x5"),
                                          ("ReceivedSvTimeNanos", "abc")])
def test_garbled_field_names_line(shared_data, tmp_path, field, value):
    lines, ln = _edit_raw(_lines(shared_data / PIXEL6), 7, **{field: value})
    with pytest.raises(InputFormatError, match=rf"log.txt:{ln}: field {field}="):
        read_android(_write(tmp_path, lines))


def test_no_raw_records(shared_data):
    with pytest.raises(EmptyInputError, match="all_sensors.txt"):
        read_android(shared_data / "gnss/android/measurements/all_sensors.txt")


def test_missing_file(tmp_path):
    with pytest.raises(InputNotFoundError):
        read_android(tmp_path / "nope.txt")


def test_raw_without_header(tmp_path):
    p = _write(tmp_path, ["Raw,1,2,3"])
    with pytest.raises(InputFormatError, match="no '# Raw,' header"):
        read_android(p)


# --------------------------------------------------------------------------- signals


def test_signal_names_from_carrier():
    const = np.array(["G", "G", "E", "E", "C", "C", "R", "R", "J", "R"])
    f = np.array([1575.42e6 + 30, 1176.45e6, 1575.42e6, 1176.45e6, 1561.098e6, 1176.45e6,
                  1602e6 + 5 * 0.5625e6, 1602e6 - 7 * 0.5625e6, 1575.42e6, 1234.0e6])
    sig, k = signal_from_carrier(const, f)
    assert list(sig) == ["L1", "L5", "E1", "E5a", "B1I", "B2a", "G1", "G1", "L1", "unknown"]
    assert k[6] == 5 and k[7] == -7 and np.isnan(k[0])
    assert list(sv_names(["G", "R", "J"], [10, 7, 193])) == ["G10", "R7", "J193"]


# --------------------------------------------------------------------------- issue 21

@pytest.mark.parametrize("value", ["inf", "1e309", "-Infinity"])
def test_infinite_integer_field_is_a_bad_field(shared_data, tmp_path, value):
    # Issue 21 defect 2: OverflowError in _as_int.
    lines, ln = _edit_raw(_lines(shared_data / PIXEL6), 7, HardwareClockDiscontinuityCount=value)
    p = _write(tmp_path, lines)
    with pytest.raises(InputFormatError,
                       match=rf"log.txt:{ln}: field HardwareClockDiscontinuityCount=.* not a finite"):
        read_android(p)
    full = read_android(shared_data / PIXEL6, keep_invalid=True)
    got = read_android(p, on_bad_lines="skip", keep_invalid=True)
    assert [k for k, _ in got.bad_lines] == [ln]
    assert len(got.raw) == len(full.raw) - 1
    assert set(full.raw["line"]) - set(got.raw["line"]) == {ln}


def test_invalid_utf8_plus_non_numeric_field(shared_data, tmp_path):
    # Issue 21 defect 2: UnicodeDecodeError from the bad-field diagnosis.
    lines, ln_text = _edit_raw(_lines(shared_data / PIXEL6), 9, Cn0DbHz="28.9x")
    raw = [i for i, s in enumerate(lines) if s.startswith("Raw,")]
    k = raw[3]
    data = [s.encode() for s in lines]
    data[k] = data[k][:40] + b"\xff\xfe" + data[k][42:]
    p = tmp_path / "log.txt"
    p.write_bytes(b"\n".join(data))
    with pytest.raises(InputFormatError, match=rf"log.txt:{k + 1}: byte .* not UTF-8"):
        read_android(p)
    got = read_android(p, on_bad_lines="skip", keep_invalid=True)
    full = read_android(shared_data / PIXEL6, keep_invalid=True)
    assert sorted(k for k, _ in got.bad_lines) == sorted([k + 1, ln_text])
    assert set(full.raw["line"]) - set(got.raw["line"]) == {k + 1, ln_text}


@pytest.mark.parametrize("field, value", [("Svid", "1e300"), ("Cn0DbHz", "99999999999999999999999"),
                                          ("Cn0DbHz", "-3")])
def test_impossible_field_value_is_a_bad_field(shared_data, tmp_path, field, value):
    # Found by tests/fuzz: these parsed into satellite "G1e+300" and a 1e23 dB-Hz C/N0.
    lines, ln = _edit_raw(_lines(shared_data / PIXEL6), 7, **{field: value})
    p = _write(tmp_path, lines)
    with pytest.raises(InputFormatError, match=rf"log.txt:{ln}: field {field}=.* is outside"):
        read_android(p)
    got = read_android(p, on_bad_lines="skip")
    assert [k for k, _ in got.bad_lines] == [ln] and got.raw["cn0_dbhz"].between(0, 100).all()


def test_raw_header_without_cn0_column_is_corrupt(shared_data, tmp_path):
    # Found by tests/fuzz: "# Raw,...,Cn DbHz,..." (one byte lost) gave every row NaN C/N0.
    lines = [ln.replace(",Cn0DbHz,", ",Cn DbHz,") if ln.startswith("# Raw,") else ln
             for ln in _lines(shared_data / PIXEL6)]
    with pytest.raises(InputFormatError, match="'# Raw,' header has no column Cn0DbHz"):
        read_android(_write(tmp_path, lines))
