"""Station tables: an infinite or impossible height is refused, an empty one falls back (issue #21)."""

import numpy as np
import pandas as pd
import pytest

from gisvis.batch.horizons import read_stations
from gisvis.errors import InputFormatError


@pytest.mark.parametrize("col, value", [("height_m", "inf"), ("height_m", "1e309"),
                                        ("z_m", "-inf"), ("z_m", "2e5")])
def test_impossible_heights_are_refused_by_station(tmp_path, col, value):
    p = tmp_path / "st.csv"
    p.write_text(f"station_id,x,y,{col}\na,10,20,1.5\nb,11,21,{value}\n")
    with pytest.raises(InputFormatError, match=rf"station\(s\) b .*{col}"):
        read_stations(p, crs="EPSG:28992")


def test_an_empty_height_is_kept_as_missing(tmp_path):
    p = tmp_path / "st.csv"
    p.write_text("station_id,x,y,height_m\na,10,20,1.5\nb,11,21,\n")
    st = read_stations(p, crs="EPSG:28992")
    assert st["height_m"].iloc[0] == 1.5 and np.isnan(st["height_m"].iloc[1])
    assert isinstance(st, pd.DataFrame)
