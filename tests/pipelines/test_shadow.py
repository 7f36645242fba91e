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


def test_filters_reach_the_reader_and_their_report_the_result(sample_dir, tmp_path):
    # issue #17: a shipped session with BiasUncertaintyNanos raised in every 4th epoch
    from android_edit import edit_raw, raw_records, read_lines, write_lines

    from gisvis.errors import CoverageError, MeasurementsDroppedWarning, MeasurementsFilteredError

    d = sample_dir / "sessions" / "low_rise"
    lines = read_lines(d / "gnss_log.txt.gz")
    n_ep = len({ep for _, ep, _ in raw_records(lines)})
    log = write_lines(tmp_path / "r.txt", edit_raw(
        lines, "BiasUncertaintyNanos", lambda ep, f: 500.0 if ep % 4 == 0 else None))
    dsm = sample_dir / "campus_dsm.tif"
    kw = {"half_width_m": 4.0, "spacing_m": 2.0, "max_distance_m": 60.0}
    with pytest.warns(MeasurementsDroppedWarning, match="--max-bias-sigma-ns"):
        res, _ = shadow_match_log(log, d / "nav.rnx.gz", dsm, max_bias_sigma_ns=40.0, **kw)
    rep = res.drop_report
    assert rep["n_epochs"] == n_ep and rep["n_epochs_kept"] == n_ep - len(range(0, n_ep, 4))
    assert res.params["n_epochs"] == rep["n_epochs_kept"]
    with pytest.raises(MeasurementsFilteredError, match="--max-bias-sigma-ns"):
        shadow_match_log(log, d / "nav.rnx.gz", dsm, max_bias_sigma_ns=1e-3, **kw)
    with pytest.raises(CoverageError, match="lon,lat"):
        shadow_match_log(log, d / "nav.rnx.gz", dsm, initial=(37.5, 127.0), initial_crs="EPSG:4326", **kw)
