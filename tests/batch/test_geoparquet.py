"""GeoParquet output of the scale merges: read back equal to the GeoPackage output.

Truth: the GeoPackage written by the same batch (itself checked against
whole-DSM single-station sweeps in test_horizon_scale.py), layer by layer.
"""

import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pyogrio
import pytest
import shapely
from click.testing import CliRunner
from pyproj import CRS

from gisvis.cli.main import cli
from gisvis.errors import InputFormatError, OutputExistsError
from gisvis.batch.horizons import horizon_batch, work_dir_for
from gisvis.skymask.parquet import (read_parquet_provenance, read_skymasks_parquet,
                                     write_skymasks_parquet)
from gisvis.skymask import read_gpkg_provenance, read_skymasks

from scale_synth import MAXD, RD

gpd = pytest.importorskip("geopandas")


@pytest.fixture(scope="module")
def both(tmp_path_factory, dsm_path, stations_csv):
    d = tmp_path_factory.mktemp("pq")
    # every layer: the full one-row-per-station table (the compact default: test_horizons_compact)
    kw = dict(crs=RD, max_distance_m=MAXD, chunk_size=5, progress=False, layers="all")
    g = horizon_batch(dsm_path, stations_csv, d / "h.gpkg", **kw).output
    p = horizon_batch(dsm_path, stations_csv, d / "h.parquet", **kw).output
    return g, p


def test_parquet_masks_equal_gpkg_masks(both):
    g, p = both
    a = {m.station_id: m for m in read_skymasks(g)}
    b = read_skymasks_parquet(p)
    assert len(b) == len({m.station_id for m in b}) == 48  # each station once
    assert {m.station_id: m for m in b} == a
    assert not work_dir_for(p).exists() and not list(p.parent.glob(".*h.parquet*"))


def test_parquet_columns_equal_gpkg_layers(both):
    g, p = both
    t = gpd.read_parquet(p).set_index("station_id").sort_index()
    assert CRS.from_user_input(RD) == t.crs
    for col in ("geometry", "footprint", "glyph", "skyline"):
        assert t[col].crs == t.crs  # CRS preserved on every geometry column
    st = pyogrio.read_dataframe(g, layer="station").set_index("station_id").sort_index()
    for c in st.columns.drop("geometry"):
        assert t[c].tolist() == st[c].tolist(), c
    assert shapely.equals_exact(t.geometry.values, st.geometry.values, 0).all()
    assert shapely.has_z(t.geometry.values).all()
    for layer, col in (("skymask_footprint", "footprint"), ("skymask_glyph", "glyph"),
                       ("skyline", "skyline")):
        ref = pyogrio.read_dataframe(g, layer=layer).set_index("station_id").sort_index()
        a, b = t[col].values, ref.geometry.values
        assert (shapely.is_missing(a) == shapely.is_missing(b)).all(), layer
        ok = ~shapely.is_missing(a)
        if layer == "skymask_footprint":  # the GeoPackage's is the compact, simplified one
            tol = read_gpkg_provenance(g)[0]["skymask_format"]["footprint_tolerance_m"]
            assert (shapely.hausdorff_distance(a[ok], b[ok]) <= tol + 1e-9).all()
            continue
        assert shapely.equals_exact(a[ok], b[ok], 0).all(), layer
    bp = pyogrio.read_dataframe(g, layer="barrier_points", read_geometry=False)
    for sid, grp in bp.groupby("station_id"):
        grp = grp.sort_values("az_deg")
        for k in ("az_deg", "el_deg", "dist_m", "x_m", "y_m", "z_m", "edge"):
            assert np.array_equal(np.asarray(t.loc[sid, k]), grp[k].to_numpy(),
                                  equal_nan=True), (sid, k)
    # provenance travels in the file metadata, same record as the GeoPackage's
    prov, ref = read_parquet_provenance(p), read_gpkg_provenance(g)[0]
    assert prov["params"] == ref["params"] and prov["dsm"] == ref["dsm"]
    geo = json.loads(pq.read_schema(p).metadata[b"geo"])
    assert geo["primary_column"] == "geometry"
    assert geo["columns"]["geometry"]["geometry_types"] == ["Point Z"]
    xs = t.geometry.x
    assert geo["columns"]["geometry"]["bbox"][0] == xs.min()


def test_parquet_resumes_and_is_atomic(tmp_path, dsm_path, stations_csv, both, monkeypatch):
    import gisvis.skymask.parquet as GP

    out = tmp_path / "r.parquet"
    calls = {"n": 0}
    orig = GP.skymasks_to_table

    def dies(*a, **k):  # killed during the final merge, after the first row group
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed in the merge")
        return orig(*a, **k)
    monkeypatch.setattr(GP, "skymasks_to_table", dies)
    kw = dict(crs=RD, max_distance_m=MAXD, chunk_size=5, progress=False, layers="all")
    with pytest.raises(KeyboardInterrupt):
        write_skymasks_parquet(read_skymasks(both[0]), out, stations_per_group=10)
    assert not out.exists() and list(tmp_path.iterdir()) == []  # no partial file
    monkeypatch.undo()
    horizon_batch(dsm_path, stations_csv, out, **kw)
    with pytest.raises(OutputExistsError):
        horizon_batch(dsm_path, stations_csv, out, **kw)
    assert sorted(m.station_id for m in read_skymasks_parquet(out)) == \
        sorted(m.station_id for m in read_skymasks(both[0]))
    with pytest.raises(InputFormatError):
        read_skymasks_parquet(tmp_path / "nope.parquet")


def test_cli_batch_parquet(tmp_path, dsm_path, stations_csv, both):
    out = tmp_path / "cli.parquet"
    # no --chunk-size: the automatic tiling
    r = CliRunner().invoke(cli, ["horizon", "batch", str(dsm_path), str(stations_csv), "--crs",
                                 RD, "--max-distance-m", str(MAXD), "--executor", "processes:2", "--quiet",
                                 "--layers", "all", "-o", str(out)])
    assert r.exit_code == 0, r.output
    got = {m.station_id: m for m in read_skymasks_parquet(out)}
    assert got == {m.station_id: m for m in read_skymasks(both[0])}


def test_points_parquet_equals_gpkg_layers(tmp_path):
    """The summary point layers: one GeoParquet table == the GeoPackage's layers stacked."""
    from gisvis.batch.sessions import write_points_gpkg

    df = pd.DataFrame({"session_id": ["a", "b", "c"], "status": ["done", "done", "failed"],
                       "mean_x_m": [155000.25, 155010.5, np.nan],
                       "mean_y_m": [463000.125, 463020.0, np.nan], "n": [3.0, 4.0, np.nan]})
    ok = df[df["mean_x_m"].notna()]
    layers = {"wls_all": (ok, "mean_x_m", "mean_y_m", RD),
              "selected": (ok.iloc[:1], "mean_x_m", "mean_y_m", RD),
              "empty": (ok.iloc[:0], "mean_x_m", "mean_y_m", RD)}
    write_points_gpkg(tmp_path / "s.gpkg", layers, overwrite=False)
    write_points_gpkg(tmp_path / "s.parquet", layers, overwrite=False)
    t = gpd.read_parquet(tmp_path / "s.parquet")
    assert t.crs == CRS.from_user_input(RD)
    assert list(t["layer"].unique()) == ["wls_all", "selected"]
    for name in ("wls_all", "selected"):
        ref = pyogrio.read_dataframe(tmp_path / "s.gpkg", layer=name)
        got = t[t["layer"] == name].drop(columns="layer").reset_index(drop=True)
        assert got.columns.tolist() == ref.columns.tolist()
        pd.testing.assert_frame_equal(pd.DataFrame(got.drop(columns="geometry")),
                                      pd.DataFrame(ref.drop(columns="geometry")))
        assert shapely.equals_exact(got.geometry.values, ref.geometry.values, 0).all()
    with pytest.raises(OutputExistsError):
        write_points_gpkg(tmp_path / "s.parquet", layers, overwrite=False)
    # all layers empty: the fallback attribute table
    empty = {"wls_all": (ok.iloc[:0], "mean_x_m", "mean_y_m", RD)}
    write_points_gpkg(tmp_path / "e.parquet", empty, overwrite=False,
                      fallback=df[["session_id", "status"]])
    e = gpd.read_parquet(tmp_path / "e.parquet")
    assert e["session_id"].tolist() == ["a", "b", "c"] and e.geometry.isna().all()


def test_position_batch_parquet_summary(tmp_path, sessions_dir, dsm):
    from gisvis.batch.positions import position_batch

    out = tmp_path / "o"
    s, table = position_batch(sessions_dir, out, dsm=dsm, progress=False,
                              summary_format="parquet")
    assert set(table["status"]) == {"done"}
    assert not (out / "sessions_summary.gpkg").exists()
    t = gpd.read_parquet(out / "sessions_summary.parquet")
    csv = pd.read_csv(out / "sessions_summary.csv").set_index("session_id")
    w = t[t["layer"] == "wls_all"].set_index("session_id")
    assert sorted(w.index) == sorted(csv.index)  # each session once
    for sid, r in w.iterrows():  # points at the solution means of the (truth-checked) CSV
        assert (r.geometry.x, r.geometry.y) == pytest.approx(
            (csv.loc[sid, "wls_all_mean_x_m"], csv.loc[sid, "wls_all_mean_y_m"]), abs=1e-9)
    assert t.crs is not None
    r = CliRunner().invoke(cli, ["position", "batch", str(sessions_dir), "--dsm", str(dsm),
                                 "-o", str(out), "--summary-format", "bogus"])
    assert r.exit_code == 2 and "bogus" in r.output
