"""gisvis.pipelines.shadow: shadow_match_log's argument checks."""

import pytest

from gisvis.errors import ParameterError
from gisvis.pipelines.shadow import shadow_match_log
from gisvis.sample import sample_paths


@pytest.mark.parametrize("initial", [(1.0,), ("a", "b"), 5, (1.0, 2.0, 3.0)])
def test_a_bad_initial_point_raises_parameter_error(initial):
    # refused before the log is read (the log and nav files here do not exist)
    with pytest.raises(ParameterError, match="initial must be"):
        shadow_match_log("no_log.txt", "no_nav.rnx", str(sample_paths()["dsm"]), initial=initial)
