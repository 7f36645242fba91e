"""horizon_batch / read_stations: windowed batches equal whole-DSM runs; resume; bad input."""

import math

import numpy as np
import pandas as pd
import pytest
from pyproj import CRS, Transformer

import gisvis.batch.horizons as B
import gisvis.batch.checkpoint as C
from gisvis.errors import (CheckpointError, CoverageError, CRSError, InputFormatError,
                           NodataError, OutputExistsError)
from gisvis.grid import Grid, to_crs
from gisvis.horizon import compute_horizon
from gisvis.batch.horizons import horizon_batch, read_stations, work_dir_for
from gisvis.provenance import file_sha256
from gisvis.io.raster import write_raster
from gisvis.batch.checkpoint import read_state
from gisvis.skymask import LAYERS, read_gpkg_provenance, read_skymasks

RD = "EPSG:28992"
GRID = Grid(1000.0, 2120.0, 1.0, 120, 120, to_crs(RD))
MAXD = 30.0


def scene():
    rng = np.random.default_rng(42)
    dsm = np.zeros(GRID.shape)
    for _ in range(25):
        r, c = rng.integers(0, 112, 2)
        # quarter metres: exact in the float32 GeoTIFF
        dsm[r:r + rng.integers(2, 8), c:c + rng.integers(2, 8)] = round(rng.uniform(4, 25) * 4) / 4
    return dsm


@pytest.fixture(scope="module")
def dsm_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("dsm") / "dsm.tif"
    write_raster(p, scene(), GRID)
    return p


@pytest.fixture(scope="module")
def station_table():
    rng = np.random.default_rng(7)
    dsm = scene()
    xs, ys = [], []
    while len(xs) < 30:  # stations on the street (height 0), away from roofs
        x, y = rng.uniform(1002, 1118), rng.uniform(2002, 2118)
        r, c = int(2120 - y), int(x - 1000)
        if dsm[r, c] == 0:
            xs.append(x)
            ys.append(y)
    return pd.DataFrame({"Name": [f"st{i:02d}" for i in range(30)], "Easting": xs,
                         "Northing": ys})


@pytest.fixture()
def stations_csv(tmp_path, station_table):
    p = tmp_path / "stations.csv"
    station_table.to_csv(p, index=False)
    return p


def run(dsm_path, stations, out, **kw):
    # every layer: the full masks read back exactly (the compact default: test_horizons_compact)
    kw.setdefault("layers", "all")
    kw.setdefault("crs", RD)
    kw.setdefault("max_distance_m", MAXD)
    kw.setdefault("chunk_size", 4)
    kw.setdefault("progress", False)
    return horizon_batch(dsm_path, stations, out, **kw).output


def by_id(path):
    masks = read_skymasks(path)
    ids = [m.station_id for m in masks]
    assert len(ids) == len(set(ids)), "a station appears twice"
    return {m.station_id: m for m in masks}


# -- results ----------------------------------------------------------------------------------
def test_batch_equals_whole_dsm_single_runs(tmp_path, dsm_path, stations_csv, station_table):
    out = run(dsm_path, stations_csv, tmp_path / "out.gpkg")
    got = by_id(out)
    assert sorted(got) == sorted(station_table["Name"])
    whole = (scene(), GRID)  # the full DSM in memory: no windowing at all
    for _, row in station_table.iterrows():
        ref = compute_horizon(whole, row.Easting, row.Northing, max_distance_m=MAXD,
                              station_id=row.Name)
        assert got[row.Name] == ref


def test_batch_on_engine_equals_windowed_runs(tmp_path, dsm_path, stations_csv):
    # A HorizonEngine is used as prepared (no window reads): same sky masks
    # as the windowed run on the file, and as the brute force.
    from gisvis.horizon import HorizonEngine
    from gisvis.horizon import _reference as R

    eng = HorizonEngine(dsm_path)
    got = by_id(run(eng, stations_csv, tmp_path / "eng.gpkg", chunk_size=7))
    ref = by_id(run(dsm_path, stations_csv, tmp_path / "file.gpkg"))
    assert got.keys() == ref.keys()
    for sid in ref:
        assert got[sid] == ref[sid]
    m = got["st03"]
    bf = R.ray_mask(scene(), GRID, m.observer[0], m.observer[1], m.observer[2], m.az_deg, MAXD)
    np.testing.assert_allclose(m.el_deg, bf["el_deg"], atol=1e-9)
    np.testing.assert_array_equal(m.edge, bf["edge"])


def test_batch_wall_analytic(tmp_path):
    dsm = np.zeros((60, 60))
    dsm[:, 40] = 10.0  # a N-S wall whose west face is at x = 40
    g = Grid(0.0, 60.0, 1.0, 60, 60, to_crs(RD))
    st = pd.DataFrame({"id": ["a", "b"], "x": [30.5, 20.5], "y": [30.5, 30.5]})
    out = horizon_batch((dsm, g), st, tmp_path / "w.gpkg", crs=RD, max_distance_m=50.0,
                        progress=False).output
    m = by_id(out)  # the compact default: el as float32, distances in steps of <= 1.2 mm
    for sid, x in (("a", 30.5), ("b", 20.5)):
        assert m[sid].el_deg[90] == pytest.approx(math.degrees(math.atan((10 - 1.5) / (40 - x))),
                                                  rel=1e-6)
        assert m[sid].dist_m[90] == pytest.approx(40 - x, abs=0.6e-3)


def test_layers_counts_crs_and_provenance(tmp_path, dsm_path, stations_csv):
    import pyogrio
    out = run(dsm_path, stations_csv, tmp_path / "out.gpkg", step_deg=2.0)
    n = 30
    counts = {name: pyogrio.read_info(out, layer=name)["features"] for name in LAYERS}
    assert counts == {"skymask_footprint": n, "skymask_glyph": n, "skyline": n,
                      "barrier_points": n * 180, "station": n}
    for name in LAYERS:
        assert CRS(pyogrio.read_info(out, layer=name)["crs"]) == CRS(RD)
    fp = pyogrio.read_dataframe(out, layer="skymask_footprint")  # the compact layer
    assert fp["station_id"].is_unique and fp["svf"].between(0, 1).all()
    gl = pyogrio.read_dataframe(out, layer="skymask_glyph")  # the full layers as before
    assert (gl["step_deg"] == 2.0).all() and (gl["max_dist_m"] == MAXD).all()
    rec = read_gpkg_provenance(out, "station")
    assert rec[-1]["dsm"]["sha256"] == file_sha256(dsm_path)
    assert rec[-1]["params"]["n_stations"] == n
    assert not work_dir_for(out).exists()


def test_streamed_barrier_points_equal_the_geopandas_layer(tmp_path, dsm_path, stations_csv,
                                                           station_table, monkeypatch):
    """The batch streams its big layer through Arrow; it must read back like the
    GeoDataFrame that skymasks_to_geodataframes builds from masks computed in
    memory on the whole DSM, and every layer keeps an R-tree spatial index."""
    import sqlite3

    import pyogrio

    from gisvis.skymask import skymasks_to_geodataframes

    monkeypatch.setattr(B, "_FLUSH_STATIONS", 7)  # the small layers in several appends
    out = run(dsm_path, stations_csv, tmp_path / "out.gpkg", step_deg=3.0)
    assert sorted(by_id(out)) == sorted(station_table["Name"])
    whole = (scene(), GRID)
    masks = [compute_horizon(whole, r.Easting, r.Northing, max_distance_m=MAXD, step_deg=3.0,
                             station_id=r.Name) for r in station_table.itertuples()]
    ref = skymasks_to_geodataframes(masks, layers=["barrier_points"])["barrier_points"]
    got = pyogrio.read_dataframe(out, layer="barrier_points")
    got = got.sort_values(["station_id", "az_deg"], kind="stable").reset_index(drop=True)
    ref = ref.sort_values(["station_id", "az_deg"], kind="stable").reset_index(drop=True)
    assert list(got.columns) == list(ref.columns)
    for c in ref.columns.drop("geometry"):
        assert got[c].dtype == ref[c].dtype, c
        np.testing.assert_array_equal(got[c].to_numpy(), ref[c].to_numpy())
    assert got.geometry.isna().sum() == ref.geometry.isna().sum()
    ok = ~ref.geometry.isna().to_numpy()
    assert got.geometry[ok].has_z.all()
    np.testing.assert_array_equal(got.geometry[ok].get_coordinates(include_z=True).to_numpy(),
                                  ref.geometry[ok].get_coordinates(include_z=True).to_numpy())
    con = sqlite3.connect(out)
    try:
        idx = {r[0] for r in con.execute("SELECT table_name FROM gpkg_extensions "
                                         "WHERE extension_name = 'gpkg_rtree_index'")}
        n_bp = con.execute("SELECT count(*) FROM rtree_barrier_points_geom").fetchone()[0]
    finally:
        con.close()
    assert idx == set(LAYERS)
    assert n_bp == int(ok.sum())


def test_windows_are_bounded(tmp_path, dsm_path, stations_csv, monkeypatch):
    seen = []
    orig = B._DSM.read

    def spy(self, r0, c0, h, w):
        arr, g = orig(self, r0, c0, h, w)
        seen.append(arr.shape)
        return arr, g
    monkeypatch.setattr(B._DSM, "read", spy)
    run(dsm_path, stations_csv, tmp_path / "out.gpkg", block_size_m=30.0)
    side = (30.0 + 2 * (MAXD + 2)) / GRID.res + 2
    assert seen and all(h <= side and w <= side for h, w in seen)
    assert all(h * w < GRID.width * GRID.height for h, w in seen)


def test_per_station_height_and_z(tmp_path, dsm_path, station_table):
    st = station_table.iloc[:3].copy()
    st["height_m"] = [1.5, 10.0, np.nan]
    st["z_m"] = [np.nan, np.nan, 7.0]
    out = run(dsm_path, st, tmp_path / "h.gpkg", observer_height_m=2.0)
    got = by_id(out)
    r = st.iloc[1]
    ref = compute_horizon(dsm_path, r.Easting, r.Northing, observer_height_m=10.0,
                          max_distance_m=MAXD)
    assert got["st01"].observer == ref.observer
    assert np.array_equal(got["st01"].el_deg, ref.el_deg)
    assert got["st02"].observer[2] == 7.0


def test_progress_bar_and_quiet(tmp_path, dsm_path, stations_csv, capsys):
    run(dsm_path, stations_csv, tmp_path / "a.gpkg", progress=True)
    assert "30/30" in capsys.readouterr().err
    run(dsm_path, stations_csv, tmp_path / "b.gpkg", progress=False)
    assert capsys.readouterr().err == ""


# -- resume ----------------------------------------------------------------------------------
def crash_after(monkeypatch, n_ok):
    calls = {"n": 0, "stations": 0}
    orig = B._compute_chunk

    def flaky(dsm, stations, kw, *rest):
        calls["n"] += 1
        if calls["n"] > n_ok:
            raise KeyboardInterrupt("killed")
        calls["stations"] += len(stations)
        return orig(dsm, stations, kw, *rest)
    monkeypatch.setattr(B, "_compute_chunk", flaky)
    return calls


def test_resume_after_crash_equals_clean_run(tmp_path, dsm_path, stations_csv, monkeypatch):
    clean = by_id(run(dsm_path, stations_csv, tmp_path / "clean.gpkg"))
    out = tmp_path / "out.gpkg"
    crash_after(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, stations_csv, out)
    assert not out.exists()
    man = read_state(work_dir_for(out))
    n_done = len(man["stations"])
    assert len(man["chunks"]) == 3 and n_done == sum(len(v) for v in man["chunks"].values())
    assert 3 <= n_done <= 12
    monkeypatch.undo()
    calls = crash_after(monkeypatch, 10**6)
    run(dsm_path, stations_csv, out)
    assert calls["stations"] == 30 - n_done  # only the stations left were computed
    got = by_id(out)
    assert got == clean
    assert not work_dir_for(out).exists()


def test_chunk_written_but_not_recorded_is_not_duplicated(tmp_path, dsm_path, stations_csv,
                                                         monkeypatch):
    clean = by_id(run(dsm_path, stations_csv, tmp_path / "clean.gpkg"))
    out = tmp_path / "out.gpkg"
    orig = C.append_line
    calls = {"n": 0}

    def dies(path, line):
        calls["n"] += 1
        if calls["n"] == 3:  # 2 chunks recorded in the journal; the 3rd chunk is orphaned
            raise KeyboardInterrupt("killed between chunk and journal")
        return orig(path, line)
    monkeypatch.setattr(C, "append_line", dies)
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, stations_csv, out)
    work = work_dir_for(out)
    assert len(list(work.glob("chunk_*.npz"))) == 3
    assert len(read_state(work)["chunks"]) == 2
    monkeypatch.undo()
    assert by_id(run(dsm_path, stations_csv, out)) == clean


def test_resume_with_other_params_raises(tmp_path, dsm_path, stations_csv, monkeypatch):
    out = tmp_path / "out.gpkg"
    crash_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, stations_csv, out)
    monkeypatch.undo()
    with pytest.raises(CheckpointError, match="other parameters"):
        run(dsm_path, stations_csv, out, step_deg=2.0)
    run(dsm_path, stations_csv, out, step_deg=2.0, resume=False)
    assert {m.n for m in by_id(out).values()} == {180}


def test_checkpoint_discarded_with_overwrite(tmp_path, dsm_path, stations_csv, monkeypatch):
    out = tmp_path / "out.gpkg"
    crash_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, stations_csv, out)
    monkeypatch.undo()
    run(dsm_path, stations_csv, out, max_distance_m=20.0, overwrite=True)
    assert {m.params["max_distance_m"] for m in by_id(out).values()} == {20.0}


def test_moved_station_after_checkpoint_raises(tmp_path, dsm_path, station_table, monkeypatch):
    out = tmp_path / "out.gpkg"
    crash_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, station_table, out)
    monkeypatch.undo()
    man = read_state(work_dir_for(out))
    moved = station_table.copy()
    sid = next(iter(man["stations"]))
    moved.loc[moved["Name"] == sid, "Easting"] += 0.5
    with pytest.raises(CheckpointError, match=sid):
        run(dsm_path, moved, out)


# -- fail fast -------------------------------------------------------------------------------
def test_stations_outside_fail_before_work(tmp_path, dsm_path, station_table, monkeypatch):
    calls = crash_after(monkeypatch, 10**6)
    st = station_table.copy()
    st.loc[3, "Easting"] = 5000.0
    st.loc[7, "Northing"] = -1.0
    out = tmp_path / "out.gpkg"
    with pytest.raises(CoverageError) as ei:
        run(dsm_path, st, out)
    assert "st03" in str(ei.value) and "st07" in str(ei.value) and "2 station" in str(ei.value)
    assert calls["n"] == 0 and not out.exists() and not work_dir_for(out).exists()


def test_station_on_nodata(tmp_path, monkeypatch):
    calls = crash_after(monkeypatch, 10**6)
    dsm = np.zeros((40, 40))
    dsm[10:12, 10:12] = np.nan
    g = Grid(0.0, 40.0, 1.0, 40, 40, to_crs(RD))
    st = pd.DataFrame({"id": ["ok", "hole"], "x": [30.5, 10.5], "y": [30.5, 29.5]})
    with pytest.raises(NodataError, match="1 station.*hole"):
        horizon_batch((dsm, g), st, tmp_path / "n.gpkg", crs=RD, max_distance_m=10.0,
                      progress=False)
    assert calls["n"] == 0
    out = horizon_batch((dsm, g), st.iloc[:1], tmp_path / "n.gpkg", crs=RD,
                        max_distance_m=10.0, progress=False).output
    assert list(by_id(out)) == ["ok"]


def test_existing_output_refused(tmp_path, dsm_path, stations_csv, monkeypatch):
    out = tmp_path / "out.gpkg"
    out.write_bytes(b"keep")
    calls = crash_after(monkeypatch, 10**6)
    with pytest.raises(OutputExistsError):
        run(dsm_path, stations_csv, out)
    assert out.read_bytes() == b"keep" and calls["n"] == 0


# -- read_stations ---------------------------------------------------------------------------
def test_read_stations_aliases_and_crs_sources(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("Station,EASTING,northing,Height\nA,85000,447500,2.0\nB,85010,447510,1.0\n")
    with pytest.raises(CRSError, match="crs"):
        read_stations(p)
    st = read_stations(p, crs=RD)
    assert list(st["station_id"]) == ["A", "B"] and list(st["x_m"]) == [85000, 85010]
    assert list(st["height_m"]) == [2.0, 1.0] and CRS(st.crs) == CRS(RD)
    p.with_suffix(".prj").write_text(CRS(RD).to_wkt())
    assert CRS(read_stations(p).crs) == CRS(RD)
    q = tmp_path / "c.csv"
    q.write_text("x,y,crs\n1,2,EPSG:28992\n3,4,EPSG:28992\n")
    st = read_stations(q)
    assert CRS(st.crs) == CRS(RD) and list(st["station_id"]) == ["1", "2"]


def test_read_stations_lonlat_hint_and_reprojection(tmp_path):
    p = tmp_path / "ll.csv"
    p.write_text("id,lon,lat\nd,4.3676,52.0114\n")
    with pytest.raises(CRSError, match="EPSG:4326"):
        read_stations(p)
    st = read_stations(p, crs="EPSG:4326", dsm_crs=RD)
    x, y = Transformer.from_crs(4326, RD, always_xy=True).transform(4.3676, 52.0114)
    assert st["x_m"][0] == pytest.approx(x, abs=1e-6) and st["y_m"][0] == pytest.approx(y, abs=1e-6)
    assert CRS(st.crs) == CRS(RD)


@pytest.mark.filterwarnings("ignore:.crs. was not provided")
def test_read_stations_vector_files(tmp_path):
    import geopandas as gpd
    from shapely import Point
    gdf = gpd.GeoDataFrame({"name": ["p", "q"]}, geometry=[Point(85000, 447500, 3.5),
                                                          Point(85001, 447501, 4.0)], crs=RD)
    f = tmp_path / "st.gpkg"
    gdf.to_file(f, engine="pyogrio")
    st = read_stations(f, dsm_crs=RD)
    assert list(st["station_id"]) == ["p", "q"] and list(st["z_m"]) == [3.5, 4.0]
    gj = tmp_path / "st.geojson"
    gdf.to_crs(4326).to_file(gj, engine="pyogrio")
    st = read_stations(gj, dsm_crs=RD)
    assert np.allclose(st["x_m"], [85000, 85001], atol=1e-4)
    nocrs = tmp_path / "nocrs.gpkg"
    gpd.GeoDataFrame({"name": ["p"]}, geometry=[Point(1, 2)]).to_file(nocrs, engine="pyogrio")
    with pytest.raises(CRSError):
        read_stations(nocrs)
    assert CRS(read_stations(nocrs, crs=RD).crs) == CRS(RD)
    with pytest.raises(CRSError):
        read_stations(f, crs="EPSG:4326")


@pytest.mark.parametrize("text, match", [
    ("id,x,y\na,1,2\na,3,4\n", "duplicate"),
    ("id,x,y\na,1,zz\n", "non-numeric"),
    ("id,foo,bar\na,1,2\n", "x and y"),
    ("id,x,y\na,1,\n", "non-finite"),
])
def test_read_stations_bad_csv(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputFormatError, match=match):
        read_stations(p, crs=RD)


def test_read_stations_missing_file(tmp_path):
    with pytest.raises(InputFormatError):
        read_stations(tmp_path / "nope.csv", crs=RD)


# -- real data -------------------------------------------------------------------------------
@pytest.mark.slow
def test_goteborg_stations_in_wgs84(tmp_path, shared_data):
    """Real 1 m DSM (EPSG:3007); stations given in lon/lat are reprojected and windowed."""
    import geopandas as gpd
    from gisvis.io.raster import read_raster

    dsm_p = shared_data / "dsm" / "goteborg_DSM.tif"
    dem_p = shared_data / "dsm" / "goteborg_DEM.tif"
    if not (dsm_p.exists() and dem_p.exists()):
        pytest.skip("Göteborg rasters missing")
    dsm, g = read_raster(dsm_p)
    dem, _ = read_raster(dem_p)
    street = np.argwhere(np.abs(dsm - dem) < 0.1)  # open ground: surface == terrain
    rng = np.random.default_rng(0)
    rc = street[rng.choice(len(street), 6, replace=False)]
    x, y = g.xy(rc[:, 0], rc[:, 1])
    lon, lat = Transformer.from_crs(g.crs, 4326, always_xy=True).transform(x, y)
    f = tmp_path / "st.geojson"
    gpd.GeoDataFrame({"name": [f"g{i}" for i in range(6)]},
                     geometry=gpd.points_from_xy(lon, lat), crs=4326).to_file(f, engine="pyogrio")
    out = horizon_batch(dsm_p, f, tmp_path / "g.gpkg", max_distance_m=50.0, chunk_size=2,
                        block_size_m=40.0, progress=False, layers="all").output
    got = by_id(out)
    st = read_stations(f, dsm_crs=g.crs)
    assert np.allclose(st["x_m"], x, atol=1e-6) and np.allclose(st["y_m"], y, atol=1e-6)
    for _, row in st.iterrows():
        ref = compute_horizon(dsm_p, row.x_m, row.y_m, max_distance_m=50.0,
                              station_id=row.station_id)
        assert got[row.station_id] == ref
    svf = [m.sky_view_factor() for m in got.values()]
    assert all(0 < s <= 1 for s in svf)
