"""gisvis.pointcloud.filters against brute force and plain numpy masks.

The outlier reference is PDAL's ``filters.outlier`` statistical method written out as an
O(N^2) loop over full distance rows (tests/helpers/knn_reference.py), on a few thousand points: real AHN3
points with injected far points, and a synthetic cloud with duplicates.
"""

import numpy as np
import pyproj
import pytest

from gisvis.errors import EmptyInputError, ParameterError
from gisvis.pointcloud import PointCloud, read_points
from gisvis.pointcloud.filters import (NOISE_CLASSES, PointFilters, filter_points,
                                       mean_knn_distance, outlier_mask)
from knn_reference import brute_mean_knn, brute_outliers  # tests/helpers

RD = pyproj.CRS("EPSG:28992")


@pytest.fixture(scope="module")
def real_sample(delft_laz):
    """3,000 real AHN3 points plus 40 points 5-30 m above and below the surface."""
    c = read_points(delft_laz, crs=RD)
    rng = np.random.default_rng(7)
    i = rng.choice(len(c), 3000, replace=False)
    x, y, z = c.x[i], c.y[i], c.z[i]
    j = rng.choice(3000, 40, replace=False)
    zo = z[j] + rng.choice([-1, 1], 40) * rng.uniform(5, 30, 40)
    return np.r_[x, x[j]], np.r_[y, y[j]], np.r_[z, zo]


@pytest.mark.parametrize("k,mult", [(8, 2.0), (4, 1.0), (16, 3.0)])
def test_outliers_equal_brute_force_on_real_points(real_sample, k, mult):
    x, y, z = real_sample
    np.testing.assert_allclose(mean_knn_distance(x, y, z, k), brute_mean_knn(x, y, z, k),
                               rtol=1e-9, atol=1e-9)
    got = outlier_mask(x, y, z, k, mult)
    want = brute_outliers(x, y, z, k, mult)
    assert np.array_equal(got, want)
    assert want.sum() > 0


def test_outliers_with_duplicates_equal_brute_force():
    rng = np.random.default_rng(3)
    x, y, z = rng.uniform(0, 50, (3, 2000))
    x[:200], y[:200], z[:200] = x[200:400], y[200:400], z[200:400]  # exact duplicates
    x[-5:], z[-5:] = 500.0, 300.0  # a small far cluster
    assert np.array_equal(outlier_mask(x, y, z, 6, 2.0), brute_outliers(x, y, z, 6, 2.0))


def test_outlier_block_boundary_does_not_matter(monkeypatch):
    from gisvis.pointcloud import filters

    rng = np.random.default_rng(5)
    x, y, z = rng.normal(0, 10, (3, 3000))
    whole = mean_knn_distance(x, y, z, 8)
    monkeypatch.setattr(filters, "_QUERY_BLOCK", 777)
    assert np.array_equal(mean_knn_distance(x, y, z, 8), whole)


def _cloud(n=1000, seed=0):
    rng = np.random.default_rng(seed)
    return PointCloud(rng.uniform(0, 100, n), rng.uniform(0, 100, n), rng.uniform(-5, 40, n),
                      RD, rng.choice([1, 2, 6, 7, 18], n), None, "synthetic")


def test_noise_classes_dropped_by_default_kept_on_request():
    c = _cloud()
    noise = np.isin(c.classification, [7, 18])
    out, rep = filter_points(c)
    assert np.array_equal(out.x, c.x[~noise]) and rep.removed == {"noise": int(noise.sum())}
    kept, rep2 = filter_points(c, keep_noise=True)
    assert len(kept) == len(c) and rep2.removed == {}
    assert NOISE_CLASSES == (7, 18)


def test_height_window_equals_numpy_mask_and_counts_after_noise():
    c = _cloud()
    out, rep = filter_points(c, z_min=0.0, z_max=30.0)
    noise = np.isin(c.classification, [7, 18])
    inside = (c.z >= 0) & (c.z <= 30)
    assert np.array_equal(out.z, c.z[~noise & inside])
    assert rep.removed == {"noise": int(noise.sum()), "z_window": int((~noise & ~inside).sum())}
    assert rep.n_out == len(out) and str(len(out)) in rep.line()


def test_all_filters_in_order_and_report_adds_up():
    c = _cloud(3000, seed=2)
    out, rep = filter_points(c, z_max=35.0, outlier_k=8, outlier_std=1.5)
    step = c.filter(~np.isin(c.classification, [7, 18]) & (c.z <= 35.0))
    want = ~brute_outliers(step.x, step.y, step.z, 8, 1.5)
    assert np.array_equal(out.x, step.x[want])
    assert rep.removed["outliers"] == int((~want).sum())
    assert rep.n_in == len(c) and rep.n_out == len(out)
    d = rep.as_dict()
    assert d["outlier_k"] == 8 and d["points_kept"] == len(out)


def test_chunk_reports_add_up_to_the_whole():
    c = _cloud(2000, seed=4)
    whole = PointFilters(z_min=1.0)
    whole.apply_local(c)
    chunked = PointFilters(z_min=1.0)
    a = chunked.apply_local(c.filter(slice(0, 700)))
    b = chunked.apply_local(c.filter(slice(700, None)))
    assert chunked.report.removed == whole.report.removed
    assert chunked.report.n_in == whole.report.n_in == 2000
    assert len(a) + len(b) == whole.report.n_out


def test_empty_after_filters_names_the_option():
    c = _cloud()
    with pytest.raises(EmptyInputError, match="--z-min/--z-max"):
        filter_points(c, z_min=100.0)
    only_noise = PointCloud([0, 1, 2], [0, 1, 0], [0, 0, 0], RD, [7, 18, 7])
    with pytest.raises(EmptyInputError, match="--keep-noise"):
        filter_points(only_noise)


@pytest.mark.parametrize("kw", [dict(z_min=5, z_max=1), dict(z_min=float("nan")),
                                dict(z_max="high"), dict(outlier_k=0), dict(outlier_k=2.5),
                                dict(outlier_std=-1), dict(keep_noise="yes")])
def test_bad_settings(kw):
    with pytest.raises(ParameterError):
        filter_points(_cloud(), **kw)


def test_input_not_modified():
    c = _cloud()
    x0 = c.x.copy()
    filter_points(c, z_min=10.0, outlier_k=4)
    assert np.array_equal(c.x, x0)


def test_read_points_with_filters_equals_filter_points(delft_laz, tmp_path):
    from gisvis.pointcloud import iter_point_chunks

    whole = read_points(delft_laz, crs=RD)
    flt = PointFilters(z_min=1.0, z_max=20.0, outlier_k=8)
    got = read_points(delft_laz, crs=RD, filters=flt)
    want, rep = filter_points(whole, z_min=1.0, z_max=20.0, outlier_k=8)
    assert np.array_equal(got.x, want.x) and flt.report.removed == rep.removed
    local = PointFilters(z_max=20.0)
    parts = list(iter_point_chunks(delft_laz, crs=RD, chunk_size=50_000, filters=local))
    assert np.array_equal(np.concatenate([p.z for p in parts]), whole.z[whole.z <= 20.0])
    assert local.report.removed == {"noise": 0, "z_window": int((whole.z > 20.0).sum())}
    with pytest.raises(ParameterError, match="outlier"):
        iter_point_chunks(delft_laz, crs=RD, filters=PointFilters(outlier_k=8))
    with pytest.raises(ParameterError, match="PointFilters"):
        read_points(delft_laz, crs=RD, filters={"z_min": 1})


def test_coloured_photogrammetric_ply_through_the_filters(real_sample, tmp_path):
    # a binary PLY as photogrammetry tools write it (float xyz, uchar rgb, no classes)
    x, y, z = real_sample
    ply = tmp_path / "photo.ply"
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex %d\nproperty double x\n"
            "property double y\nproperty double z\nproperty uchar red\nproperty uchar green\n"
            "property uchar blue\nend_header\n" % x.size).encode()
    rec = np.zeros(x.size, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("r", "u1"),
                                  ("g", "u1"), ("b", "u1")])
    rec["x"], rec["y"], rec["z"] = x, y, z
    rec["r"] = np.arange(x.size) % 256
    ply.write_bytes(head + rec.tobytes())
    flt = PointFilters(outlier_k=8)
    got = read_points(ply, crs=RD, filters=flt)
    keep = ~brute_outliers(x, y, z, 8, 2.0)
    assert np.array_equal(got.x, x[keep]) and np.array_equal(got.z, z[keep])
    assert flt.report.removed == {"noise": 0, "outliers": int((~keep).sum())}
