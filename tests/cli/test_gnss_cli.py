"""``gisvis gnss observables|predict``: outputs equal the Python API; errors are one line, exit 1."""

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.gnss.observables import compute_observables, read_observables
from gisvis.method.predict import predict_visibility
from gisvis.skymask import SkyMask

RD = "EPSG:28992"


def invoke(*args):
    return CliRunner().invoke(cli, ["gnss", *map(str, args)])


@pytest.fixture(scope="module")
def data(shared_data, tmp_path_factory):
    g = shared_data / "gnss"
    dev = g / "google_decimeter_2022" / "device_gnss.csv"
    if not dev.is_file():
        pytest.skip(f"{dev} missing")
    # GnssLogger log from the Raw columns of Google's table (see tests/gnss/test_observables.py).
    lines = dev.read_text().splitlines()
    hdr = lines[0].split(",")
    cols = hdr[1:hdr.index("ArrivalTimeNanosSinceGpsEpoch")]
    log = tmp_path_factory.mktemp("gnsscli") / "gnss_log.txt"
    log.write_text("\n".join(["# Raw," + ",".join(cols)]
                             + ["Raw," + ",".join(ln.split(",")[1:1 + len(cols)]) for ln in lines[1:]]) + "\n")
    return {"log": log, "nav": g / "rinex" / "nav" / "brdc1190.21n",
            "pixel6": g / "android" / "measurements" / "pixel6.txt"}


def test_observables_equals_api(data, tmp_path):
    out = tmp_path / "obs.csv"
    rx = "-2696236.766,-4297680.734,3852385.341"
    r = invoke("observables", data["log"], "--nav", data["nav"], "--receiver", rx, "-o", out)
    assert r.exit_code == 0, r.output
    api = compute_observables(data["log"], nav=data["nav"], receiver=tuple(map(float, rx.split(","))))
    pd.testing.assert_frame_equal(read_observables(out), api.table, check_dtype=True)
    assert "ephemeris: 60/166 rows, 7/21 satellites" in r.output
    assert "no record for the satellite: R12" in r.output and "state: no code lock" in r.output
    # --quiet prints nothing; parquet output; existing output refused without --overwrite.
    q = invoke("observables", data["log"], "--nav", data["nav"], "--quiet", "-o", tmp_path / "o.parquet")
    assert q.exit_code == 0 and q.output == ""
    again = invoke("observables", data["log"], "--nav", data["nav"], "-o", out)
    assert again.exit_code == 1 and "exists" in again.output and "Traceback" not in again.output


def test_observables_no_ephemeris_one_line_no_output(data, tmp_path):
    out = tmp_path / "bad.csv"
    r = invoke("observables", data["pixel6"], "--nav", data["nav"], "-o", out)
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "no measurement has a valid ephemeris" in lines[0]
    assert "pixel6.txt" in lines[0] and "brdc1190.21n" in lines[0]
    assert list(tmp_path.iterdir()) == []  # no partial output, no sidecar


@pytest.mark.parametrize("args", [["--receiver", "1,2"], ["--receiver", "here"], []])
def test_observables_bad_options(data, tmp_path, args):
    extra = [] if not args else ["--nav", data["nav"]]
    r = invoke("observables", data["log"], *extra, *args, "-o", tmp_path / "o.csv")
    assert r.exit_code == 1 and r.output.startswith("Error: ") and "Traceback" not in r.output
    assert list(tmp_path.iterdir()) == []


def test_predict_equals_api(data, tmp_path):
    obs = tmp_path / "obs.csv"
    assert invoke("observables", data["log"], "--nav", data["nav"], "-o", obs, "--quiet").exit_code == 0
    n = 360
    az = np.arange(n, dtype=float)
    el = np.where((az >= 90) & (az < 270), 40.0, 20.0)  # a wall to the south
    m = SkyMask(az, el, np.full(n, 20.0), 85000 + np.sin(np.radians(az)) * 20, 447500 + np.cos(np.radians(az)) * 20,
                np.full(n, 10.0), np.zeros(n, bool), (85000.0, 447500.0, 1.5), RD, {"north": "grid"}, "YU1")
    gpkg = tmp_path / "mask.gpkg"
    m.write_gpkg(gpkg)
    out = tmp_path / "pred.csv"
    r = invoke("predict", obs, "--skymask", gpkg, "--station-id", "YU1", "-o", out)
    assert r.exit_code == 0, r.output
    pe, ps = predict_visibility(read_observables(obs), m)
    back = pd.read_csv(out, dtype={"pred_visible": "boolean", "station_id": str})
    assert len(back) == len(pe)
    np.testing.assert_array_equal(back.gps_time_ns.to_numpy(), pe.gps_time_ns.to_numpy())
    np.testing.assert_allclose(back.margin_deg, pe.margin_deg, rtol=0, atol=1e-12, equal_nan=True)
    assert back.pred_visible.isna().sum() == pe.pred_visible.isna().sum() == 14 * 6
    summ = pd.read_csv(tmp_path / "pred_sv.csv")
    assert summ.pred_class.tolist() == ps.pred_class.tolist()
    vis = ps[ps.pred_class == "visible"].sv.tolist()
    assert f"visible: {', '.join(vis)}" in r.output and "station YU1" in r.output
    again = invoke("predict", obs, "--skymask", gpkg, "-o", out)
    assert again.exit_code == 1 and len(again.output.strip().splitlines()) == 1


def test_predict_missing_columns_one_line(tmp_path):
    obs = tmp_path / "obs.csv"
    pd.DataFrame({"gps_time_ns": [1], "sv": ["G1"]}).to_csv(obs, index=False)
    n = 8
    az = np.arange(n) * 45.0
    m = SkyMask(az, np.full(n, 10.0), np.ones(n), az, az, az, np.zeros(n, bool), (0.0, 0.0, 0.0), RD, {}, "A")
    m.write(tmp_path / "m.csv")
    r = invoke("predict", obs, "--skymask", tmp_path / "m.csv", "-o", tmp_path / "p.csv")
    assert r.exit_code == 1 and "el_deg" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "p.csv").exists()


def test_observables_filter_flags_and_drop_report(data, tmp_path):
    # issue #17: the real GSDC 2022 log with BiasUncertaintyNanos raised in every 3rd epoch
    import json

    from android_edit import edit_raw, raw_records, read_lines, write_lines

    lines = read_lines(data["log"])
    eps = sorted({ep for _, ep, _ in raw_records(lines)})
    raised = {ep for ep in eps if ep % 3 == 0}
    log = write_lines(tmp_path / "raised.txt", edit_raw(
        lines, "BiasUncertaintyNanos", lambda ep, f: 1e3 if ep in raised else None))
    out = tmp_path / "obs.csv"
    r = invoke("observables", log, "--nav", data["nav"], "--max-bias-sigma-ns", "100", "-o", out)
    assert r.exit_code == 0, r.output
    api = compute_observables(log, nav=data["nav"], max_bias_sigma_ns=100.0)
    side = json.loads((tmp_path / "obs.csv.json").read_text())
    assert side["drop_report"] == json.loads(json.dumps(api.drop_report))
    assert side["params"]["max_bias_sigma_ns"] == 100.0
    bias = next(f for f in api.drop_report["filters"] if f["parameter"] == "max_bias_sigma_ns")
    assert bias["epochs"] == len(raised) and bias["flag"] == "--max-bias-sigma-ns"
    assert f"{len(eps) - len(raised)}/{len(eps)} epochs kept" in r.output
    assert ("Warning:" in r.output) == (len(raised) > 0.2 * len(eps))
    # a threshold that empties the log: one line naming the filter and its flag
    bad = invoke("observables", log, "--nav", data["nav"], "--max-bias-sigma-ns", "1e-3",
                 "-o", tmp_path / "none.csv")
    assert bad.exit_code == 1 and "--max-bias-sigma-ns" in bad.output
    assert len(bad.output.strip().splitlines()) == 1


def test_on_bad_lines_reaches_the_nav_reader(data, tmp_path):
    import json

    src = data["nav"].read_text().splitlines()
    i = next(k for k, ln in enumerate(src) if "END OF HEADER" in ln) + 1 + 8 * 20 + 2
    bad = list(src)
    bad[i] = bad[i][:30] + "garbage" + bad[i][37:]  # one number of one record made unreadable
    nav = tmp_path / "bad.21n"
    nav.write_text("\n".join(bad) + "\n")
    r = invoke("observables", data["log"], "--nav", nav, "-o", tmp_path / "e.csv")
    assert r.exit_code == 1 and f"bad.21n:{i + 1}:" in r.output
    r = invoke("observables", data["log"], "--nav", nav, "--on-bad-lines", "skip", "-o", tmp_path / "s.csv")
    assert r.exit_code == 0, r.output
    assert "1 bad line(s) skipped" in r.output
    side = json.loads((tmp_path / "s.csv.json").read_text())
    assert side["drop_report"]["bad_lines_by_file"] == {"log": 0, "nav": 1}
