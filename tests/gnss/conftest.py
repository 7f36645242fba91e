"""Fixtures shared by the GNSS tests."""

import pytest


@pytest.fixture(scope="module")
def gnss_dir(shared_data):
    d = shared_data / "gnss"
    if not (d / "sp3").is_dir():
        pytest.skip(f"{d / 'sp3'} missing")
    return d
