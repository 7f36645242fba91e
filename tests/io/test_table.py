"""gisvis.io.table, the one CSV / Parquet / GeoParquet writer.

References are independent of the writer: pandas.read_csv, the raw bytes and gzip read
the CSVs back, pyarrow.parquet the Parquet files, geopandas.read_parquet the GeoParquet.
"""

from __future__ import annotations

import gzip
import json

import geopandas as gpd
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from shapely import Point

from gisvis.errors import EmptyInputError, OutputExistsError
from gisvis.io.table import (PROVENANCE_KEY, GeoParquetStream, write_csv, write_geoparquet,
                             write_parquet, write_text)

CRS = "EPSG:28992"
RECORD = {"software": "gisvis test", "params": {"a": 1}, "inputs": []}


def _frame():
    rng = np.random.default_rng(3)
    return pd.DataFrame({"x": rng.normal(size=20) * 1e4, "n": np.arange(20, dtype=np.int64),
                         "name": [f"s{i}" for i in range(20)], "ok": np.arange(20) % 3 == 0})


def _gdf():
    return gpd.GeoDataFrame({"station_id": ["a", "b", "c"], "svf": [0.25, np.nan, 1.0]},
                            geometry=[Point(85000, 447500, 1.0), Point(85010, 447505, 2.0),
                                      Point(85020, 447490, 3.5)], crs=CRS)


class _Boom(Exception):
    pass


# --------------------------------------------------------------------------- CSV

def test_csv_round_trip_exact(tmp_path):
    df = _frame()
    p = write_csv(df, tmp_path / "t.csv")
    assert p == tmp_path / "t.csv"
    back = pd.read_csv(p)
    pd.testing.assert_frame_equal(back, df)  # round-trip float precision, no index
    raw = p.read_bytes()
    assert b"\r" not in raw and raw.count(b"\n") == len(df) + 1
    assert raw.startswith(b"x,n,name,ok\n")


def test_csv_float_format_and_options(tmp_path):
    df = pd.DataFrame({"a": [1.23456789, np.nan], "b": ["u", "v"]})
    p = write_csv(df, tmp_path / "f.csv", float_format="%.3f", na_rep="NA")
    assert p.read_text() == "a,b\n1.235,u\nNA,v\n"
    q = write_csv(df.set_index("b"), tmp_path / "i.csv", index=True, float_format="%.1f")
    assert q.read_text() == "b,a\nu,1.2\nv,\n"


def test_csv_gzip_deterministic(tmp_path):
    df = _frame()
    a = write_csv(df, tmp_path / "a.csv.gz")
    b = write_csv(df, tmp_path / "b.csv.gz")
    assert a.read_bytes() == b.read_bytes()  # no time stamp, no (temporary) name in the header
    assert a.read_bytes()[:2] == b"\x1f\x8b"
    assert gzip.decompress(a.read_bytes()) == write_csv(df, tmp_path / "p.csv").read_bytes()
    pd.testing.assert_frame_equal(pd.read_csv(a), df)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv.gz", "b.csv.gz", "p.csv"]


def test_text_plain_and_gzip(tmp_path):
    text = "a\r\nb\n\u00e9\n"
    p = write_text(tmp_path / "t.txt", text)
    assert p.read_bytes() == text.encode("utf-8")  # as given: no line-ending translation
    a = write_text(tmp_path / "a.txt.gz", text)
    b = write_text(tmp_path / "b.txt.gz", text)
    assert a.read_bytes() == b.read_bytes() == gzip.compress(text.encode(), compresslevel=9, mtime=0)
    assert gzip.decompress(a.read_bytes()) == text.encode("utf-8")
    with pytest.raises(OutputExistsError):
        write_text(p, "new")
    assert p.read_bytes() == text.encode("utf-8")
    write_text(p, "new", overwrite=True, encoding="ascii")
    assert p.read_bytes() == b"new"
    with pytest.raises(UnicodeEncodeError):
        write_text(tmp_path / "x.txt", "\u00e9", encoding="ascii")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.txt.gz", "b.txt.gz", "t.txt"]


def test_csv_overwrite(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("old\n")
    with pytest.raises(OutputExistsError):
        write_csv(_frame(), p)
    assert p.read_text() == "old\n"
    write_csv(_frame(), p, overwrite=True)
    pd.testing.assert_frame_equal(pd.read_csv(p), _frame())


def test_csv_failing_write_leaves_nothing(tmp_path):
    class Bad(pd.DataFrame):
        def to_csv(self, path_or_buf=None, **kw):
            super().to_csv(path_or_buf, **kw)  # a partial file exists when it fails
            raise _Boom

    with pytest.raises(_Boom):
        write_csv(Bad(_frame()), tmp_path / "t.csv")
    with pytest.raises(_Boom):
        write_csv(Bad(_frame()), tmp_path / "t.csv.gz")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- Parquet

@pytest.mark.parametrize("as_table", [False, True])
def test_parquet_round_trip_and_metadata(tmp_path, as_table):
    df = _frame()
    src = pa.Table.from_pandas(df, preserve_index=False) if as_table else df
    p = write_parquet(src, tmp_path / "t.parquet",
                      metadata={"gisvis": RECORD, "note": "text", b"raw": b"\x00\x01"})
    tbl = pq.read_table(p)
    pd.testing.assert_frame_equal(tbl.to_pandas(), df)
    md = tbl.schema.metadata
    assert json.loads(md[b"gisvis"]) == RECORD
    assert md[b"note"] == b"text" and md[b"raw"] == b"\x00\x01"
    assert b"pandas" in md  # pandas' own metadata is kept
    assert pq.ParquetFile(p).metadata.row_group(0).column(0).compression == "SNAPPY"


def test_parquet_compression(tmp_path):
    p = write_parquet(_frame(), tmp_path / "z.parquet", compression="zstd")
    assert pq.ParquetFile(p).metadata.row_group(0).column(0).compression == "ZSTD"
    pd.testing.assert_frame_equal(pq.read_table(p).to_pandas(), _frame())


def test_parquet_overwrite(tmp_path):
    p = tmp_path / "t.parquet"
    p.write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        write_parquet(_frame(), p)
    assert p.read_bytes() == b"old"
    write_parquet(_frame(), p, overwrite=True)
    assert pq.read_table(p).num_rows == 20


def test_parquet_failing_write_leaves_nothing(tmp_path, monkeypatch):
    def bad(table, where, **kw):
        with open(where, "wb") as f:  # a partial file exists when it fails
            f.write(b"PAR1")
        raise _Boom

    monkeypatch.setattr(pq, "write_table", bad)
    with pytest.raises(_Boom):
        write_parquet(_frame(), tmp_path / "t.parquet")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- GeoParquet

def test_geoparquet_round_trip_and_provenance(tmp_path):
    gdf = _gdf()
    p = write_geoparquet(gdf, tmp_path / "g.parquet", provenance_record=RECORD)
    back = gpd.read_parquet(p)
    assert back.crs == gdf.crs
    pd.testing.assert_frame_equal(pd.DataFrame(back.drop(columns="geometry")),
                                  pd.DataFrame(gdf.drop(columns="geometry")))
    assert back.geometry.geom_equals_exact(gdf.geometry, 0).all()
    assert back.geometry.has_z.all()
    md = pq.read_schema(p).metadata
    assert json.loads(md[PROVENANCE_KEY.encode()]) == RECORD
    geo = json.loads(md[b"geo"])
    assert geo["primary_column"] == "geometry"
    assert pq.ParquetFile(p).metadata.row_group(0).column(0).compression == "ZSTD"
    q = write_geoparquet(gdf, tmp_path / "n.parquet")  # no record: no key
    assert PROVENANCE_KEY.encode() not in pq.read_schema(q).metadata


def test_geoparquet_overwrite(tmp_path):
    p = tmp_path / "g.parquet"
    p.write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        write_geoparquet(_gdf(), p)
    assert p.read_bytes() == b"old"
    write_geoparquet(_gdf(), p, overwrite=True)
    assert len(gpd.read_parquet(p)) == 3


def test_geoparquet_failing_write_leaves_nothing(tmp_path, monkeypatch):
    def bad(table, where, **kw):
        with open(where, "wb") as f:
            f.write(b"PAR1")
        raise _Boom

    monkeypatch.setattr(pq, "write_table", bad)  # fails after to_parquet wrote the file
    with pytest.raises(_Boom):
        write_geoparquet(_gdf(), tmp_path / "g.parquet", provenance_record=RECORD)
    assert list(tmp_path.iterdir()) == []


def test_geoparquet_stream(tmp_path):
    gdf = _gdf()
    s = GeoParquetStream(tmp_path / "s.parquet")
    with pytest.raises(EmptyInputError):
        s.close()
    s.write(gdf.iloc[:2])
    s.write(gdf.iloc[2:])
    assert s.n_rows == 3
    s.close({PROVENANCE_KEY: RECORD, "text": "t"})
    pf = pq.ParquetFile(tmp_path / "s.parquet")
    assert pf.metadata.num_row_groups == 2
    md = pf.schema_arrow.metadata
    assert json.loads(md[PROVENANCE_KEY.encode()]) == RECORD and md[b"text"] == b"t"
    geo = json.loads(md[b"geo"])["columns"]["geometry"]
    assert geo["bbox"] == [85000.0, 447490.0, 85020.0, 447505.0]
    assert geo["geometry_types"] == ["Point Z"]
    back = gpd.read_parquet(tmp_path / "s.parquet")
    assert back.crs == gdf.crs and list(back.station_id) == ["a", "b", "c"]
    assert back.geometry.geom_equals_exact(gdf.geometry.reset_index(drop=True), 0).all()
