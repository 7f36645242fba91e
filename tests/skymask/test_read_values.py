"""Sky-mask files with impossible values are refused when read (issue 21, defect 7).

The masks are computed by the product on the real Goteborg DSM and written by it; the
mutations are applied to the written files at test time.
"""

import math
import sqlite3

import numpy as np
import pytest

from gisvis.errors import InputFormatError
from gisvis.skymask import (
    read_skymask,
    read_skymasks,
    read_skymasks_parquet,
    write_skymasks_gpkg,
    write_skymasks_parquet,
)


@pytest.fixture(scope="module")
def masks(shared_data):
    from gisvis.horizon import compute_horizons

    dsm = shared_data / "dsm" / "goteborg_DSM.tif"
    if not dsm.is_file():
        pytest.skip(f"{dsm} missing")
    return compute_horizons(dsm, np.array([147800.5, 147850.5]), np.array([6398650.5, 6398700.5]),
                            step_deg=5.0, max_distance_m=150.0, station_ids=["s1", "s2"])


def _drop_triggers(con):
    """The R-tree triggers call SpatiaLite functions plain sqlite lacks; the edits below
    change attributes only, so the spatial index stays right without them."""
    for (name,) in con.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'").fetchall():
        con.execute(f'DROP TRIGGER "{name}"')


def _gpkg_with(tmp_path, masks, sql, params=()):
    p = tmp_path / "m.gpkg"
    write_skymasks_gpkg(masks, p, overwrite=True)
    con = sqlite3.connect(p)
    _drop_triggers(con)
    con.execute(sql, params)
    con.commit()
    con.close()
    return p


@pytest.mark.parametrize("column, value, why", [
    ("el_deg", math.inf, "within \\[-90, 90\\]"), ("el_deg", 1e300, "within \\[-90, 90\\]"),
    ("el_deg", -95.0, "within \\[-90, 90\\]"), ("dist_m", -5.0, "finite and >= 0"),
    ("dist_m", math.inf, "finite and >= 0"), ("z_m", -math.inf, "finite"),
])
def test_gpkg_impossible_value_refused(tmp_path, masks, column, value, why):
    az = float(masks[1].az_deg[7])
    p = _gpkg_with(tmp_path, masks, f"UPDATE barrier_points SET {column} = ? "
                                    "WHERE station_id = 's2' AND az_deg = ?", (value, az))
    with pytest.raises(InputFormatError, match=rf"m\.gpkg: station 's2': {column} = .* at az "
                                               rf"{az:g} deg is not {why}"):
        read_skymasks(p)
    with pytest.raises(InputFormatError, match=column):
        read_skymask(p, station_id="s2")
    # The untouched station still reads, equal to what was written.
    assert read_skymask(p, station_id="s1") == masks[0]


def test_gpkg_nan_elevation_is_unknown_not_corrupt(tmp_path, masks):
    # NaN is the documented "unknown" of el_deg/dist_m; it stays readable.
    p = _gpkg_with(tmp_path, masks, "UPDATE barrier_points SET el_deg = NULL WHERE station_id = 's1'")
    m = read_skymask(p, station_id="s1")
    assert np.isnan(m.el_deg).all() and m.az_deg.tolist() == masks[0].az_deg.tolist()


def test_gpkg_bad_params_json_is_input_format_error(tmp_path, masks):
    p = _gpkg_with(tmp_path, masks, "UPDATE station SET params_json = '{' WHERE station_id = 's1'")
    with pytest.raises(InputFormatError, match="not a readable sky mask"):
        read_skymasks(p)


@pytest.mark.parametrize("column, value", [("el_deg", np.inf), ("el_deg", 1e300), ("dist_m", -1.0)])
def test_parquet_impossible_value_refused(tmp_path, masks, column, value):
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = tmp_path / "m.parquet"
    write_skymasks_parquet(masks, p, overwrite=True)
    assert read_skymasks_parquet(p) == masks
    t = pq.read_table(p)
    vals = t.column(column).to_pylist()
    vals[0][3] = value
    t = t.set_column(t.column_names.index(column), column,
                     pa.array(vals, type=t.schema.field(column).type))
    pq.write_table(t.replace_schema_metadata(pq.read_schema(p).metadata), p)
    with pytest.raises(InputFormatError, match=rf"m\.parquet: station 's1': {column} = "):
        read_skymasks_parquet(p)
