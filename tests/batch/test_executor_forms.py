"""One ``executor=`` for every batch: each of the four jobs takes the four forms.

``None`` (in process), ``"processes:1"`` (a LocalCluster of worker processes),
a ``distributed.Client`` and a scheduler address ``"tcp://HOST:PORT"`` (both of
a small in-process ``LocalCluster(processes=False)``) must give the in-process
output exactly; anything else is refused with a ParameterError before any work.
The in-process outputs themselves are checked against independent truth in
test_horizons.py, test_positions.py, test_shadow_matches.py and test_dem_streamed.py.
"""

import json
import logging

import numpy as np
import pandas as pd
import pytest

from gisvis.batch import build_dem_streamed, horizon_batch, position_batch, shadow_batch
from gisvis.errors import ParameterError
from gisvis.grid import to_crs
from gisvis.io.raster import read_raster
from gisvis.pointcloud import PointCloud, write_las
from gisvis.skymask import read_skymasks

from scale_synth import MAXD, RD, SESSIONS

distributed = pytest.importorskip("distributed")

FORMS = ("in-process", "processes:1", "client", "address")
BAD = ("threads:2", "processes:0", "127.0.0.1:8786", 4)


@pytest.fixture(scope="module")
def thread_cluster():
    """A one-worker cluster inside this process, reachable by its tcp address."""
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  protocol="tcp", dashboard_address=None,
                                  silence_logs=logging.ERROR) as c:
        yield c


@pytest.fixture(scope="module")
def thread_client(thread_cluster):
    with distributed.Client(thread_cluster) as c:
        yield c


def executor_of(form, thread_client, thread_cluster):
    return {"in-process": None, "processes:1": "processes:1", "client": thread_client,
            "address": thread_cluster.scheduler_address}[form]


def test_the_address_is_tcp(thread_cluster):
    assert thread_cluster.scheduler_address.startswith("tcp://")


def _masks(path):
    return {m.station_id: m for m in read_skymasks(path)}


def test_horizon_batch_four_forms(tmp_path, dsm_path, stations_csv, thread_client,
                                  thread_cluster):
    st = pd.read_csv(stations_csv).iloc[:8]
    kw = dict(crs=RD, max_distance_m=MAXD, chunk_size=3, progress=False)
    got = {}
    for form in FORMS:
        s = horizon_batch(dsm_path, st, tmp_path / f"{form}.gpkg",
                          executor=executor_of(form, thread_client, thread_cluster), **kw)
        assert s.n_computed == 8 and (s.executor == "in-process") == (form == "in-process")
        got[form] = _masks(s.output)
    for form in FORMS[1:]:
        assert got[form] == got["in-process"], form
    for bad in BAD:
        with pytest.raises(ParameterError):
            horizon_batch(dsm_path, st, tmp_path / "bad.gpkg", executor=bad, **kw)
    assert not list(tmp_path.glob("bad*"))


def _position_numbers(out_dir, sid):
    d = json.loads((out_dir / f"{sid}.json").read_text())
    d.pop("timings_s")
    d.pop("provenance")
    return d


def test_position_batch_four_forms(tmp_path, sessions_dir, dsm, thread_client, thread_cluster):
    sessions = [{"session_id": SESSIONS[0],
                 "log": str(sessions_dir / SESSIONS[0] / "gnss_log.txt.gz"),
                 "nav": str(sessions_dir / SESSIONS[0] / "nav.rnx.gz")}]
    got = {}
    for form in FORMS:
        out = tmp_path / form.replace(":", "_")
        s, table = position_batch(sessions, out, dsm=dsm, progress=False,
                                  executor=executor_of(form, thread_client, thread_cluster))
        assert list(table["status"]) == ["done"], table["error"].tolist()
        got[form] = _position_numbers(out, SESSIONS[0])
    for form in FORMS[1:]:
        assert got[form] == got["in-process"], form
    for bad in BAD:
        with pytest.raises(ParameterError):
            position_batch(sessions, tmp_path / "bad", dsm=dsm, progress=False, executor=bad)
    assert not (tmp_path / "bad").exists()


def test_shadow_batch_four_forms(tmp_path, sessions_dir, dsm, thread_client, thread_cluster):
    sessions = [{"session_id": SESSIONS[0],
                 "log": str(sessions_dir / SESSIONS[0] / "gnss_log.txt.gz"),
                 "nav": str(sessions_dir / SESSIONS[0] / "nav.rnx.gz")}]
    fast = {"half_width_m": 6.0, "spacing_m": 2.0}
    got = {}
    for form in FORMS:
        out = tmp_path / form.replace(":", "_")
        s, table = shadow_batch(sessions, out, dsm=dsm, progress=False, **fast,
                                executor=executor_of(form, thread_client, thread_cluster))
        assert list(table["status"]) == ["done"], table["error"].tolist()
        score, grid = read_raster(out / f"{SESSIONS[0]}.tif")
        js = json.loads((out / f"{SESSIONS[0]}.json").read_text())
        got[form] = (score, grid, js["position"])
    for form in FORMS[1:]:
        a, b = got[form], got["in-process"]
        assert np.array_equal(a[0], b[0], equal_nan=True) and a[1] == b[1] and a[2] == b[2]
    for bad in BAD:
        with pytest.raises(ParameterError):
            shadow_batch(sessions, tmp_path / "bad", dsm=dsm, progress=False, executor=bad,
                         **fast)
    assert not (tmp_path / "bad").exists()


@pytest.fixture(scope="module")
def small_laz(tmp_path_factory):
    rng = np.random.default_rng(2)
    x = rng.uniform(1000, 1060, 15_000)
    y = rng.uniform(5000, 5040, 15_000)
    z = 10 + 3 * np.sin(x / 7) + 12 * (((x // 20) % 2) * ((y // 20) % 2))
    p = tmp_path_factory.mktemp("forms_dem") / "s.laz"
    write_las(p, PointCloud(x, y, z, crs=to_crs("EPSG:28992")))
    return p


def test_build_dem_streamed_four_forms(tmp_path, small_laz, thread_client, thread_cluster):
    got = {}
    for form in FORMS:
        s = build_dem_streamed(small_laz, tmp_path / f"{form}.tif", tile_size_m=20.0,
                               progress=False, cog=False,
                               executor=executor_of(form, thread_client, thread_cluster))
        assert s.n_partitions == 6
        got[form] = read_raster(s.output)
    for form in FORMS[1:]:
        assert got[form][1] == got["in-process"][1]
        assert np.array_equal(got[form][0], got["in-process"][0], equal_nan=True), form
    for bad in BAD:
        with pytest.raises(ParameterError):
            build_dem_streamed(small_laz, tmp_path / "bad.tif", progress=False, executor=bad)
    assert not list(tmp_path.glob("bad*"))
