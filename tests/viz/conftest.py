"""Fixtures of the viz tests: synthetic sky masks and a demo run folder."""

import numpy as np
import pytest
from viz_helpers import make_mask


@pytest.fixture
def uniform_mask():
    return make_mask(np.full(360, 30.0))


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """The demo outputs (DSM, sky masks GeoPackage/GeoJSON, summary) in a temp folder."""
    from gisvis.demo import run_demo

    out = tmp_path_factory.mktemp("demo_run")
    run_demo(out, overwrite=True, quiet=True)
    return out
