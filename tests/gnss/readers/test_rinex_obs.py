"""RINEX 3 observation reader: values against the file text, the Android log, georinex."""

import gzip
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gisvis.errors import EmptyInputError, InputFormatError, InputNotFoundError
from gisvis.gnss.readers.android import C_MPS, read_android
from gisvis.gnss.readers.rinex_obs import read_rinex_obs

PIXEL6_OBS = "gnss/android/rinex_obs/pixel6.23o"
PIXEL6_TXT = "gnss/android/measurements/pixel6.txt"


@pytest.fixture(scope="module")
def pixel6_obs(shared_data):
    return read_rinex_obs(shared_data / PIXEL6_OBS)


def test_first_record_against_text(pixel6_obs):
    """Values of the first data line, read off the file by eye."""
    # > 2023 11 07 23 43 15.0002755  0 19
    # G04  23440243.75725    150559.52625     -3537.65625        29.97225
    r = pixel6_obs.iloc[0]
    assert (r.sv, r.signal, r.rinex_code) == ("G4", "L1", "1C")
    assert r.pseudorange_m == 23440243.757
    lam = C_MPS / 1575.42e6
    assert r.prr_mps == pytest.approx(3537.656 * lam)
    assert r.adr_m == pytest.approx(150559.526 * lam)
    assert r.cn0_dbhz == 29.972
    # 2023-11-07 is GPS week 2287, day 2 (Tuesday); no leap seconds in GPS time.
    week_ns = 604800 * 10**9
    assert r.gps_time_ns == 2287 * week_ns + (2 * 86400 + 23 * 3600 + 43 * 60 + 15) * 10**9 + 275500
    assert r.utc_time_ms == 1699400595000 - 18000  # 23:43:15 GPS = 23:42:57 UTC


def test_glonass_carriers_from_slot_table(pixel6_obs):
    # GLONASS SLOT / FRQ #:  R01 1, R02 -4, R03 5 ...
    glo = pixel6_obs[pixel6_obs.constellation == "R"].drop_duplicates("sv").set_index("sv")
    assert glo.loc["R2", "glo_channel"] == -4
    assert glo.loc["R2", "carrier_hz"] == 1602e6 - 4 * 0.5625e6
    assert pixel6_obs.pseudorange_m.between(19e6, 27e6).all()


def test_same_session_as_android_log(shared_data, pixel6_obs):
    """RINEX and Raw log of one GnssLogger session give the same pseudoranges.

    The two files were decimated differently (Raw every 18 s, RINEX every 12 s,
    offset by 17 s), so they share no epoch: RINEX is interpolated (4-point
    Lagrange, the same knots for every satellite of an epoch) to the Raw epochs.
    GnssLogger's RINEX clock is steered differently from the Raw clock, leaving a
    per-epoch common offset of 4-28 m; after removing it the residuals are code
    noise plus interpolation error.  A week/day or millisecond error would show
    as >= 300 km.
    """
    a = read_android(shared_data / PIXEL6_TXT).raw
    r = pixel6_obs
    t0 = a.gps_time_ns.min()
    a = a.assign(t=(a.gps_time_ns - t0).to_numpy(np.float64) / 1e9)
    r = r.assign(t=(r.gps_time_ns - t0).to_numpy(np.float64) / 1e9)
    piv = r.pivot_table(index="t", columns=["sv", "signal"], values="pseudorange_m")
    rt = piv.index.to_numpy()
    out = []
    for (e, t), grp in a.groupby(["epoch", "t"]):
        k = np.searchsorted(rt, t)
        if k < 2 or k + 2 > len(rt):
            continue
        knots = rt[k - 2:k + 2]
        w = np.array([np.prod([(t - knots[m]) / (knots[j] - knots[m])
                               for m in range(4) if m != j]) for j in range(4)])
        sub = piv.loc[knots]
        for sv, sig, pr in zip(grp.sv, grp.signal, grp.pseudorange_m):
            if (sv, sig) in sub.columns and sub[(sv, sig)].notna().all():
                out.append((e, sv, pr - w @ sub[(sv, sig)].to_numpy()))
    d = pd.DataFrame(out, columns=["epoch", "sv", "diff"])
    assert len(d) > 700 and set(d.sv.str[0]) == {"G", "R", "E"}
    common = d.groupby("epoch")["diff"].transform("median")
    res = (d["diff"] - common).abs()
    assert common.abs().max() < 100.0
    assert res.median() < 5.0
    assert res.max() < 100.0


def test_mixed_and_multi_band_files(shared_data):
    z = read_rinex_obs(shared_data / "gnss/rinex/obs/z_tracking.rnx")
    assert set(z.constellation) == set("GRECJS")
    assert {"B1I", "B2I"} <= set(z[z.constellation == "C"].signal)
    assert set(z[z.constellation == "J"].svid) <= set(range(193, 203))
    assert set(z[z.constellation == "S"].svid) <= set(range(120, 159))
    assert z.groupby(["epoch", "sv", "rinex_code"]).size().max() == 1
    m = read_rinex_obs(shared_data / "gnss/rinex/obs/rinex_obs_mixed_types.20o")
    assert set(m.signal) == {"L1", "L5", "G1", "E1", "E5a"}
    assert m.epoch.nunique() == 5


def test_matches_georinex_when_available(shared_data, pixel6_obs):
    gr = pytest.importorskip("georinex")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = gr.load(shared_data / PIXEL6_OBS)
    ref = ds["C1C"].to_dataframe().dropna().reset_index()
    ours = pixel6_obs[pixel6_obs.rinex_code == "1C"]
    assert len(ref) == len(ours)
    ref_sv = ref.sv.str[0] + ref.sv.str[1:].astype(int).astype(str)
    key = pd.DataFrame({"sv": ref_sv, "C": ref.C1C}).sort_values(["sv", "C"])
    np.testing.assert_array_equal(key.C.to_numpy(),
                                  ours.sort_values(["sv", "pseudorange_m"]).pseudorange_m)


def _copy(shared_data, tmp_path, edit):
    lines = (shared_data / PIXEL6_OBS).read_text().split("\n")
    edit(lines)
    p = tmp_path / "x.23o"
    p.write_text("\n".join(lines))
    return p


def test_unknown_constellation_names_line(shared_data, tmp_path):
    def edit(lines):
        lines[22] = "X" + lines[22][1:]
    with pytest.raises(InputFormatError, match=r"x.23o:23: unknown constellation 'X05'"):
        read_rinex_obs(_copy(shared_data, tmp_path, edit))


def test_garbled_field_names_line(shared_data, tmp_path):
    def edit(lines):
        lines[23] = lines[23][:8] + "x" + lines[23][9:]
    with pytest.raises(InputFormatError, match=r"x.23o:24: C1C field"):
        read_rinex_obs(_copy(shared_data, tmp_path, edit))


def test_truncated_file(shared_data, tmp_path):
    def edit(lines):
        del lines[-40:]
    with pytest.raises(InputFormatError, match="truncated"):
        read_rinex_obs(_copy(shared_data, tmp_path, edit))


def test_header_only_is_empty(shared_data, tmp_path):
    def edit(lines):
        k = next(i for i, ln in enumerate(lines) if "END OF HEADER" in ln)
        del lines[k + 1:]
    with pytest.raises(EmptyInputError):
        read_rinex_obs(_copy(shared_data, tmp_path, edit))


def test_not_rinex3(tmp_path):
    p = tmp_path / "a.21o"
    p.write_text("     2.11           OBSERVATION DATA    M (MIXED)           RINEX VERSION / TYPE\n")
    with pytest.raises(InputFormatError, match="RINEX 3 only"):
        read_rinex_obs(p)
    with pytest.raises(InputNotFoundError):
        read_rinex_obs(Path(tmp_path) / "missing.23o")


def test_gzip_file_reads_the_same(pixel6_obs, shared_data, tmp_path):
    gz = tmp_path / "pixel6.23o.gz"
    gz.write_bytes(gzip.compress((shared_data / PIXEL6_OBS).read_bytes()))
    pd.testing.assert_frame_equal(read_rinex_obs(gz), pixel6_obs)


# --------------------------------------------------------------------------- issue 21

def test_file_ending_inside_satellite_block(shared_data, tmp_path):
    # Issue 21 defect 4: this raised IndexError.
    src = shared_data / PIXEL6_OBS
    lines = src.read_text().splitlines()
    last = max(i for i, ln in enumerate(lines) if ln.startswith(">"))
    nsat = int(lines[last][32:35])
    for keep in (0, 2, nsat - 1):
        cut = tmp_path / f"cut{keep}.23o"
        cut.write_text("\n".join(lines[:last + 1 + keep]) + "\n")
        with pytest.raises(InputFormatError,
                           match=rf"cut{keep}\.23o:{last + 1}: epoch announces {nsat} satellites"):
            read_rinex_obs(cut)
    got = read_rinex_obs(tmp_path / "cut2.23o", on_bad_lines="skip")
    full = read_rinex_obs(src)
    assert [line for line, _ in got.attrs["bad_lines"]] == [last + 1]
    pd.testing.assert_frame_equal(got, full[full["line"] < last + 1].reset_index(drop=True))


@pytest.mark.parametrize("value", ["inf", "nan", "1e309", "-5.000", "999.000"])
def test_implausible_cn0_refused_or_skipped(shared_data, tmp_path, value):
    # Issue 21 defect 4: an inf C/N0 was accepted.
    src = shared_data / PIXEL6_OBS
    lines = src.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("G") and i > 20)
    # the 4th observation of the first code group of GPS is S1C (C1C L1C D1C S1C)
    a = 3 + 16 * 3
    lines[k] = lines[k][:a] + value.rjust(14) + lines[k][a + 14:]
    bad = tmp_path / "cn0.23o"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=rf"cn0\.23o:{k + 1}: S1C field"):
        read_rinex_obs(bad)
    got = read_rinex_obs(bad, on_bad_lines="skip")
    full = read_rinex_obs(src)
    assert [line for line, _ in got.attrs["bad_lines"]] == [k + 1]
    pd.testing.assert_frame_equal(got, full[full["line"] != k + 1].reset_index(drop=True))
    assert got["cn0_dbhz"].between(0, 100).all()


def test_crlf_and_garbled_epoch_skip(shared_data, tmp_path):
    src = shared_data / PIXEL6_OBS
    lines = src.read_text().splitlines()
    full = read_rinex_obs(src)
    crlf = tmp_path / "crlf.23o"
    crlf.write_bytes(("\r\n".join(lines) + "\r\n").encode())
    pd.testing.assert_frame_equal(read_rinex_obs(crlf), full)
    ep = [i for i, ln in enumerate(lines) if ln.startswith(">")]
    lines[ep[3]] = lines[ep[3]][:7] + "13" + lines[ep[3]][9:]  # month 13
    bad = tmp_path / "ep.23o"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=rf"ep\.23o:{ep[3] + 1}: epoch .* out of range"):
        read_rinex_obs(bad)
    got = read_rinex_obs(bad, on_bad_lines="skip")
    inside = (full["line"] > ep[3] + 1) & (full["line"] <= ep[4])  # 1-based satellite lines
    assert [line for line, _ in got.attrs["bad_lines"]] == [ep[3] + 1]
    assert len(got) == len(full) - int(inside.sum()) and inside.any()


@pytest.mark.parametrize("old, new, why", [("C1C L1C", "C9Z L1C", "unknown RINEX signal G '9Z'"),
                                           ("C1C L1C", "C1  L1C", "'C1' is not a 3-character")])
def test_bad_observation_code_names_file(shared_data, tmp_path, old, new, why):
    # The header's codes are checked once, with the file in the message (the error used to
    # come from the signal table without it).
    src = (shared_data / PIXEL6_OBS).read_text()
    p = tmp_path / "code.23o"
    p.write_text(src.replace(old, new, 1))
    with pytest.raises(InputFormatError, match=rf"code\.23o: system G SYS / # / OBS TYPES: {why}"):
        read_rinex_obs(p)
