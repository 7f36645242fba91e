"""Session fixtures shared by the whole suite."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
SAMPLE_DIR = ROOT / "sample_dem"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (real LiDAR, DSMs, GNSS); skips the test when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def delft_laz(shared_data) -> Path:
    p = shared_data / "lidar" / "ahn3_cropped_2.laz"
    if not p.exists():
        pytest.skip(f"{p} missing")
    return p


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    """The bundled synthetic sample scene."""
    return SAMPLE_DIR


@pytest.fixture
def rng():
    """A seeded generator (the DEM tests' synthetic point clouds)."""
    import numpy as np

    return np.random.default_rng(20240607)
