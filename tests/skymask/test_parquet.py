"""gisvis.skymask.parquet: the provenance of a sky-mask GeoParquet, and bad input."""

from __future__ import annotations

import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gisvis.errors import InputFormatError, InputNotFoundError
from gisvis.io.table import PROVENANCE_KEY
from gisvis.skymask import read_parquet_provenance


def test_provenance_is_the_stored_record(tmp_path):
    p = tmp_path / "a.parquet"
    rec = {"software": "gisvis test", "params": {"k": 1}}
    tbl = pa.table({"x": [1]}).replace_schema_metadata({PROVENANCE_KEY: json.dumps(rec)})
    pq.write_table(tbl, p)
    assert read_parquet_provenance(p) == rec
    pq.write_table(pa.table({"x": [1]}), tmp_path / "b.parquet")
    assert read_parquet_provenance(tmp_path / "b.parquet") == {}


def test_missing_or_foreign_file_is_a_gisvis_error(tmp_path):
    with pytest.raises(InputNotFoundError, match="no.parquet: no such file"):
        read_parquet_provenance(tmp_path / "no.parquet")
    (tmp_path / "t.parquet").write_text("not parquet\n")
    with pytest.raises(InputFormatError, match="t.parquet: not a Parquet file"):
        read_parquet_provenance(tmp_path / "t.parquet")
