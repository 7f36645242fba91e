"""Shared fixtures for the scale-out tests: one 2-worker LocalCluster, one DSM scene."""

import logging

import pytest

from gisvis.io.raster import write_raster
from scale_synth import GRID, SESSIONS, scene, street_stations


@pytest.fixture(scope="session")
def dsm_path(tmp_path_factory):
    p = tmp_path_factory.mktemp("scale") / "dsm.tif"
    write_raster(p, scene(), GRID)
    return p


@pytest.fixture(scope="session")
def stations_csv(tmp_path_factory):
    p = tmp_path_factory.mktemp("scale_st") / "stations.csv"
    street_stations(48).to_csv(p, index=False)
    return p


@pytest.fixture(scope="session")
def cluster():
    """One LocalCluster (2 processes x 1 thread) for the whole tests/scale run."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0", silence_logs=logging.ERROR,
                                  env={"NUMBA_NUM_THREADS": "1"}) as c:
        yield c


@pytest.fixture()
def client(cluster):
    distributed = pytest.importorskip("distributed")
    with distributed.Client(cluster) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


@pytest.fixture(scope="module")
def sessions_dir(tmp_path_factory, sample_dir):
    """A sessions folder holding two of the shipped sample sessions (symlinked)."""
    d = tmp_path_factory.mktemp("sessions")
    for s in SESSIONS:
        (d / s).symlink_to(sample_dir / "sessions" / s, target_is_directory=True)
    return d


@pytest.fixture(scope="module")
def dsm(sample_dir):
    """The sample campus DSM the sessions were simulated on."""
    return sample_dir / "campus_dsm.tif"
