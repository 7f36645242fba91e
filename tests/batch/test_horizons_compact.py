"""horizon_batch's compact default output, layers=, on_error=, and what a killed run leaves.

Truth: compute_horizon on the whole DSM in memory (no windows, no batch), the
full layers of the same batch, and analytic geometry (footprints within their
tolerance of the exact ones, shares counted directly).
"""

import sqlite3

import numpy as np
import pandas as pd
import pyogrio
import pytest
import shapely

import gisvis.batch.horizons as B
from gisvis.batch.checkpoint import read_state
from gisvis.batch.horizons import horizon_batch, work_dir_for
from gisvis.errors import CoverageError, GisvisError, NodataError
from gisvis.grid import Grid, to_crs
from gisvis.horizon import compute_horizon
from gisvis.skymask import (SkyMaskTable, read_failures, read_gpkg_provenance, read_skymask,
                            read_skymasks, write_skymasks_gpkg)

from test_horizons import GRID, MAXD, RD, scene  # noqa: F401 (fixtures below)
from test_horizons import dsm_path, station_table, stations_csv  # noqa: F401


def run(dsm, stations, out, **kw):
    kw.setdefault("crs", RD)
    kw.setdefault("max_distance_m", MAXD)
    kw.setdefault("chunk_size", 7)
    kw.setdefault("progress", False)
    return horizon_batch(dsm, stations, out, **kw)


def by_id(path):
    masks = read_skymasks(path)
    ids = [m.station_id for m in masks]
    assert len(ids) == len(set(ids)), "a station appears twice"
    return {m.station_id: m for m in masks}


def refs(station_table, **kw):
    whole = (scene(), GRID)  # the full DSM in memory: no windowing at all
    return {r.Name: compute_horizon(whole, r.Easting, r.Northing, max_distance_m=MAXD,
                                    station_id=r.Name, **kw)
            for r in station_table.itertuples()}


def assert_compact_equals(got, ref, tol_m):
    """A compact mask against the exact one, within what the encoding keeps."""
    assert got.station_id == ref.station_id and got.observer == ref.observer
    assert got.params == ref.params and got.crs == ref.crs
    np.testing.assert_array_equal(got.az_deg, ref.az_deg)
    np.testing.assert_array_equal(got.el_deg, ref.el_deg.astype(np.float32))  # float32, exactly
    np.testing.assert_array_equal(got.edge, ref.edge)
    fin = np.isfinite(ref.dist_m)
    assert (np.isfinite(got.dist_m) == fin).all()
    step = np.nanmax(ref.dist_m) / 65534  # the distance step of the encoding
    assert np.max(np.abs(got.dist_m[fin] - ref.dist_m[fin])) <= step * 0.5 + 1e-6
    # ray mode: the obstruction point lies on the ray at dist_m
    assert np.max(np.abs(got.x_m[fin] - ref.x_m[fin])) <= step + 1e-6
    assert np.max(np.abs(got.y_m[fin] - ref.y_m[fin])) <= step + 1e-6


@pytest.mark.parametrize("ext", [".gpkg", ".parquet"])
def test_compact_default_equals_whole_dsm_runs(tmp_path, dsm_path, stations_csv, station_table,
                                               ext):
    out = run(dsm_path, stations_csv, tmp_path / f"c{ext}").output
    got = by_id(out)
    ref = refs(station_table)
    assert sorted(got) == sorted(ref)
    rec = read_skymasks(out, lazy=True).record
    for sid, m in ref.items():
        assert_compact_equals(got[sid], m, rec["footprint_tolerance_m"])
        assert got[sid].sky_view_factor() == pytest.approx(m.sky_view_factor(), abs=1e-6)
    if ext == ".gpkg":  # one layer, one feature per station, parameters once in the metadata
        assert [n for n, _ in pyogrio.list_layers(out)] == ["skymask_footprint", "layer_styles"]
        fp = pyogrio.read_dataframe(out, layer="skymask_footprint")
        assert set(fp.columns) == {"station_id", "obs_x_m", "obs_y_m", "obs_z_m", "obs_h_m",
                                   "z_given", "conv_deg", "svf", "obstr_share", "profile",
                                   "geometry"}
        fp = fp.set_index("station_id")
        for sid, m in ref.items():
            assert fp.loc[sid, "svf"] == pytest.approx(m.sky_view_factor(), abs=1e-12)
            w = np.isfinite(m.el_deg)
            assert fp.loc[sid, "obstr_share"] == pytest.approx(np.mean(m.el_deg[w] > 0),
                                                               abs=1e-12)
            exact = m.footprint()
            g = fp.loc[sid, "geometry"]
            assert g.is_valid and g.geom_type == "Polygon"
            assert shapely.hausdorff_distance(g, exact) <= rec["footprint_tolerance_m"] + 1e-9
            assert g.contains(shapely.Point(m.observer[:2]))
        prov = read_gpkg_provenance(out, "skymask_footprint")[-1]
        assert prov["params"]["max_distance_m"] == MAXD and prov["params"]["layers"] == ["footprint"]
        assert prov["skymask_format"]["params"]["step_deg"] == 1.0
    assert not work_dir_for(out).exists()


def test_gpkg_and_parquet_compact_read_back_the_same(tmp_path, dsm_path, stations_csv):
    a = by_id(run(dsm_path, stations_csv, tmp_path / "c.gpkg").output)
    b = by_id(run(dsm_path, stations_csv, tmp_path / "c.parquet").output)
    assert a == b


def test_all_layers_hold_the_compact_layer_and_the_full_ones(tmp_path, dsm_path, stations_csv,
                                                             station_table):
    out = run(dsm_path, stations_csv, tmp_path / "all.gpkg", layers="all").output
    names = {n for n, _ in pyogrio.list_layers(out)}
    assert names == {"skymask_footprint", "skymask_glyph", "skyline", "barrier_points",
                     "station", "layer_styles"}
    ref = refs(station_table)
    assert by_id(out) == ref  # full masks, exact
    compact = run(dsm_path, stations_csv, tmp_path / "c.gpkg").output
    a = pyogrio.read_dataframe(out, layer="skymask_footprint").sort_values("station_id")
    b = pyogrio.read_dataframe(compact, layer="skymask_footprint").sort_values("station_id")
    assert (a["profile"].to_numpy() == b["profile"].to_numpy()).all()
    sub = run(dsm_path, stations_csv, tmp_path / "g.gpkg", layers="glyph,skyline").output
    assert {n for n, _ in pyogrio.list_layers(sub)} == {"skymask_footprint", "skymask_glyph",
                                                        "skyline", "station", "layer_styles"}


def test_old_five_layer_file_still_reads(tmp_path, station_table):
    """A file written the old way (every layer by write_skymasks_gpkg) reads back exactly."""
    ref = refs(station_table.iloc[:4])
    p = write_skymasks_gpkg(list(ref.values()), tmp_path / "old.gpkg")
    assert by_id(p) == ref
    assert read_skymask(p, "st02") == ref["st02"]


def test_lazy_table(tmp_path, dsm_path, stations_csv, station_table):
    out = run(dsm_path, stations_csv, tmp_path / "c.gpkg").output
    t = read_skymasks(out, lazy=True)
    assert isinstance(t, SkyMaskTable) and len(t) == 30
    listed = by_id(out)
    assert {m.station_id: m for m in t} == listed
    assert t.get("st05") == listed["st05"] == read_skymask(out, "st05")
    assert sorted(t.ids()) == sorted(station_table["Name"])


def test_layers_rejects_unknown(tmp_path, dsm_path, stations_csv):
    from gisvis.errors import ParameterError
    with pytest.raises(ParameterError, match="--layers"):
        run(dsm_path, stations_csv, tmp_path / "x.gpkg", layers="glyph,mesh")


# -- kills, resume -----------------------------------------------------------------------------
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


@pytest.mark.parametrize("ext", [".gpkg", ".parquet"])
def test_compact_resume_exactly_once_and_no_partial_file(tmp_path, dsm_path, stations_csv,
                                                         monkeypatch, ext):
    clean = by_id(run(dsm_path, stations_csv, tmp_path / f"clean{ext}").output)
    d = tmp_path / "run"
    d.mkdir()
    out = d / f"out{ext}"
    crash_after(monkeypatch, 2)  # dies while the writer thread streams the first chunks
    with pytest.raises(KeyboardInterrupt):
        run(dsm_path, stations_csv, out)
    assert not out.exists()
    assert [p.name for p in d.iterdir()] == [out.name + ".work"]  # no partial output
    n_done = len(read_state(work_dir_for(out))["stations"])
    assert n_done == 14
    monkeypatch.undo()
    calls = crash_after(monkeypatch, 10**6)
    s = run(dsm_path, stations_csv, out)
    assert calls["stations"] == 30 - n_done and s.resumed_items == n_done
    assert by_id(out) == clean
    assert [p.name for p in d.iterdir()] == [out.name]


def test_rerun_removes_orphans_of_a_killed_run(tmp_path, dsm_path, stations_csv):
    """SIGKILL leaves atomic_output's temporary file (and SQLite's journal) behind."""
    out = tmp_path / "out.gpkg"
    orphans = [tmp_path / ".out.k3j2h1.partial.gpkg", tmp_path / ".out.k3j2h1.partial.gpkg-journal",
               tmp_path / ".out.zz9.partial.gpkg"]
    for p in orphans:
        p.write_bytes(b"x" * 1000)
    keep = [tmp_path / ".other.k3j2h1.partial.gpkg", tmp_path / ".out.k3j2h1.partial.parquet"]
    for p in keep:
        p.write_bytes(b"y")
    run(dsm_path, stations_csv, out)
    assert not any(p.exists() for p in orphans)
    assert all(p.exists() for p in keep)  # another output's, another format's


# -- bad stations ------------------------------------------------------------------------------
def test_on_error_skip_records_failures(tmp_path, dsm_path, station_table):
    st = station_table.copy()
    st.loc[3, "Easting"] = 5000.0
    ref = refs(station_table.drop(index=3))
    with pytest.raises(CoverageError, match="st03.*--on-error skip"):
        run(dsm_path, st, tmp_path / "f.gpkg")
    for ext in (".gpkg", ".parquet"):
        s = run(dsm_path, st, tmp_path / f"s{ext}", on_error="skip")
        assert s.failures["item_id"].tolist() == ["st03"]
        assert s.failures["error_type"].tolist() == ["CoverageError"]
        f = read_failures(s.output)
        assert f.to_dict("records") == s.failures.to_dict("records")
        got = by_id(s.output)
        assert sorted(got) == sorted(ref)
        for sid, m in ref.items():
            assert_compact_equals(got[sid], m, 2.0)
    ok = run(dsm_path, station_table, tmp_path / "ok.gpkg", on_error="skip")
    assert len(ok.failures) == 0 and len(read_failures(ok.output)) == 0


def test_on_error_skip_a_station_whose_horizon_fails(tmp_path, dsm_path, station_table,
                                                     monkeypatch):
    """A failure inside a task: that station is recorded, its chunk-mates are computed."""
    orig = B._compute_chunk

    def fails_for_st04(dsm, stations, kw, *rest):
        if "st04" in set(stations["station_id"]):
            raise NodataError("st04: the sweep met something odd")
        return orig(dsm, stations, kw, *rest)
    monkeypatch.setattr(B, "_compute_chunk", fails_for_st04)
    with pytest.raises(GisvisError, match="odd"):
        run(dsm_path, station_table, tmp_path / "f.gpkg")
    s = run(dsm_path, station_table, tmp_path / "s.gpkg", on_error="skip")
    assert s.failures.to_dict("records") == [
        {"item_id": "st04", "error_type": "NodataError",
         "message": "st04: the sweep met something odd"}]
    got = by_id(s.output)
    assert sorted(got) == sorted(set(station_table["Name"]) - {"st04"})


def test_on_error_skip_nodata(tmp_path):
    dsm = np.zeros((40, 40))
    dsm[10:12, 10:12] = np.nan
    g = Grid(0.0, 40.0, 1.0, 40, 40, to_crs(RD))
    st = pd.DataFrame({"id": ["ok", "hole"], "x": [30.5, 10.5], "y": [30.5, 29.5]})
    s = horizon_batch((dsm, g), st, tmp_path / "n.parquet", crs=RD, max_distance_m=10.0,
                      progress=False, on_error="skip")
    assert s.failures["item_id"].tolist() == ["hole"] and list(by_id(s.output)) == ["ok"]
    assert read_failures(s.output)["error_type"].tolist() == ["NodataError"]


DELFT = Grid(84900.0, 447600.0, 1.0, 200, 200, to_crs(RD))  # real RD coordinates (Delft)


def _delft_lonlat():
    from pyproj import Transformer
    x, y = DELFT.x0 + 100.5, DELFT.y_top - 100.5
    return Transformer.from_crs(RD, 4326, always_xy=True).transform(x, y)


def test_swapped_xy_gets_a_hint(tmp_path):
    lon, lat = _delft_lonlat()
    dsm = (np.zeros(DELFT.shape), DELFT)
    p = tmp_path / "st.csv"
    p.write_text(f"id,x,y\nswapped,{lat},{lon}\n")  # latitude in the x column
    with pytest.raises(CoverageError, match=r"EPSG:28992.*exchanged 1 of them would fall inside"):
        horizon_batch(dsm, p, tmp_path / "o.gpkg", crs="EPSG:4326", progress=False)
    p.write_text(f"id,x,y\nright,{lon},{lat}\n")
    s = horizon_batch(dsm, p, tmp_path / "o.gpkg", crs="EPSG:4326", progress=False)
    assert list(by_id(s.output)) == ["right"]


def test_lonlat_without_crs_names_the_assumed_crs(tmp_path):
    lon, lat = _delft_lonlat()
    p = tmp_path / "st.csv"
    p.write_text(f"id,lon,lat\na,{lon},{lat}\n")
    with pytest.warns(UserWarning, match="no CRS: taken to be in the DSM's CRS"):
        with pytest.raises(CoverageError, match="no CRS.*EPSG:4326"):
            horizon_batch((np.zeros(DELFT.shape), DELFT), p, tmp_path / "o.gpkg",
                          progress=False)


def test_failures_table_is_in_the_gpkg(tmp_path, dsm_path, station_table):
    st = station_table.copy()
    st.loc[0, "Northing"] = -50.0
    s = run(dsm_path, st, tmp_path / "s.gpkg", on_error="skip")
    con = sqlite3.connect(s.output)
    try:
        rows = con.execute("SELECT item_id, error_type FROM failures").fetchall()
    finally:
        con.close()
    assert rows == [("st00", "CoverageError")]


def test_pieces_of_a_tile_share_one_window_read(tmp_path, dsm_path, stations_csv, monkeypatch):
    """In process, a tile's stations go in pieces (overlapping the writer) that read the
    tile's window once; the masks equal a run in one piece per tile."""
    import gisvis.io.raster as rio

    reads = []
    orig = rio.read_raster

    def counting(path, window=None):
        if window is not None:
            reads.append(window)
        return orig(path, window=window)
    monkeypatch.setattr(rio, "read_raster", counting)
    whole = horizon_batch(dsm_path, stations_csv, tmp_path / "one.gpkg", crs=RD,
                          max_distance_m=MAXD, progress=False)
    n_tiles, tile_reads = whole.n_partitions, list(reads)
    assert len(tile_reads) == n_tiles > 1
    reads.clear()
    monkeypatch.setattr(B, "_PIECE_STATIONS", 4)
    s = horizon_batch(dsm_path, stations_csv, tmp_path / "pieces.gpkg", crs=RD,
                      max_distance_m=MAXD, progress=False)
    assert s.n_partitions > n_tiles  # tiles cut into pieces
    assert sorted(reads) == sorted(tile_reads)  # each tile's window read once
    assert by_id(s.output) == by_id(whole.output)


@pytest.mark.parametrize("ext", [".gpkg", ".parquet"])
def test_on_error_skip_with_every_station_failing_writes_nothing(tmp_path, monkeypatch, ext):
    from gisvis.errors import EmptyInputError

    def fails(*a, **k):
        raise NodataError("the sweep met something odd")
    monkeypatch.setattr(B, "_compute_chunk", fails)
    g = Grid(0.0, 40.0, 1.0, 40, 40, to_crs(RD))
    st = pd.DataFrame({"id": ["a", "b"], "x": [30.5, 10.5], "y": [30.5, 29.5]})
    out = tmp_path / f"e{ext}"
    with pytest.raises(EmptyInputError, match="none of the 2 station.*a: NodataError"):
        horizon_batch((np.zeros((40, 40)), g), st, out, crs=RD, max_distance_m=10.0,
                      progress=False, on_error="skip")
    assert not out.exists() and not list(tmp_path.glob("*partial*"))
