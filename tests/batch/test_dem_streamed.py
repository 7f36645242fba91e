"""Streamed DEM build: equals the untiled build_dem; tiles on dask give the same raster."""

import numpy as np
import pytest

from gisvis.dem.build import build_dem
from gisvis.errors import DegenerateGeometryError, OutputExistsError, ParameterError
from gisvis.grid import to_crs
from gisvis.pointcloud import PointCloud, write_las
from gisvis.io.raster import read_raster
from gisvis.batch.dem_streamed import build_dem_streamed, work_dir_for


@pytest.fixture(scope="module")
def laz(tmp_path_factory):
    rng = np.random.default_rng(0)
    n = 60_000
    x = rng.uniform(1000, 1120, n)
    y = rng.uniform(5000, 5090, n)
    z = 10 + 3 * np.sin(x / 7) + 12 * (((x // 20) % 2) * ((y // 20) % 2))
    p = tmp_path_factory.mktemp("dem") / "a.laz"
    write_las(p, PointCloud(x, y, z, crs=to_crs("EPSG:28992")))
    return p


@pytest.fixture(scope="module")
def reference(laz, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ref.tif"
    build_dem(laz, out, res_m=0.5, quiet=True, workers=1)  # untiled: one triangulation
    return read_raster(out)


def same(a, b):
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) <= 1e-4  # float32 file; untiled vs tiled are bit-equal


def test_streamed_equals_untiled(tmp_path, laz, reference):
    s = build_dem_streamed(laz, tmp_path / "s.tif", tile_size_m=25.0, progress=False, cog=False)
    got, g = read_raster(tmp_path / "s.tif")
    assert g == reference[1]
    same(got, reference[0])
    assert s.n_items == 60_000 and s.n_partitions == 5 * 4


def test_streamed_on_dask_equals_in_process(tmp_path, laz, reference, client):
    out = build_dem_streamed(laz, tmp_path / "d.tif", tile_size_m=30.0, progress=False,
                             executor=client).output
    got, _ = read_raster(out)
    same(got, reference[0])
    import rasterio
    with rasterio.open(out) as src:  # a tiled COG
        assert src.profile["tiled"]
        assert src.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"


def test_max_method_exact(tmp_path, laz):
    ref_p = tmp_path / "m_ref.tif"
    build_dem(laz, ref_p, res_m=1.0, method="max", quiet=True)
    out = build_dem_streamed(laz, tmp_path / "m.tif", res_m=1.0, method="max",
                             tile_size_m=17.0, progress=False, cog=False).output
    a, _ = read_raster(ref_p)
    b, _ = read_raster(out)
    assert np.array_equal(a, b, equal_nan=True)


def test_bad_arguments(tmp_path, laz):
    with pytest.raises(ParameterError):
        build_dem_streamed(laz, tmp_path / "x.tif", tile_size_m=0, progress=False)
    with pytest.raises(ParameterError):
        build_dem_streamed(laz, tmp_path / "x.tif", method="idw", progress=False)
    with pytest.raises(ParameterError, match="executor must be"):
        build_dem_streamed(laz, tmp_path / "x.tif", executor="x:1", progress=False)
    (tmp_path / "e.tif").write_bytes(b"keep")
    with pytest.raises(OutputExistsError):
        build_dem_streamed(laz, tmp_path / "e.tif", progress=False)
    assert (tmp_path / "e.tif").read_bytes() == b"keep"
    assert not list(tmp_path.glob(".*spill*")) and not list(tmp_path.glob("*.work"))


@pytest.fixture(scope="module")
def gap_laz(tmp_path_factory):
    """Uneven cloud: an 8 m wide empty canal across a tile border and a sparse corner."""
    rng = np.random.default_rng(5)
    x = rng.uniform(0, 100, 30_000)
    y = rng.uniform(0, 75, 30_000)
    keep = (np.abs(x - 50) > 4) & ~((x > 75) & (y > 50) & (rng.random(x.size) < 0.97))
    x, y = x[keep] + 2000, y[keep] + 6000
    z = 5 + 0.1 * x - 2000 * 0.1 + 4 * np.cos(y / 5) + 8 * ((x // 10) % 2)
    p = tmp_path_factory.mktemp("gap") / "gap.laz"
    write_las(p, PointCloud(x, y, z, crs=to_crs("EPSG:28992")))
    return p


@pytest.mark.parametrize("max_edge_m", [None, 3.0])
def test_too_small_buffer_is_grown_until_verified(tmp_path, gap_laz, max_edge_m, client):
    """With buffer_m far too small for the canal, tiles still equal the untiled build."""
    from gisvis.dem.build import points_to_dem
    from gisvis.pointcloud import read_points

    ref_p = tmp_path / "ref.tif"
    build_dem(gap_laz, ref_p, res_m=0.5, quiet=True, workers=1, max_edge_m=max_edge_m)
    ref, grid = read_raster(ref_p)
    # the cloud really needs more buffer: unverified tiles with 0.5 m differ from the truth
    pc = read_points(gap_laz)
    naive = np.full(grid.shape, np.nan)
    n = 50  # 25 m tiles
    for r0 in range(0, grid.height, n):
        for c0 in range(0, grid.width, n):
            tg = grid.window(r0, c0, min(n, grid.height - r0), min(n, grid.width - c0))
            b = tg.bounds
            m = ((pc.x >= b[0] - 0.5) & (pc.x <= b[2] + 0.5) & (pc.y >= b[1] - 0.5)
                 & (pc.y <= b[3] + 0.5))
            naive[r0:r0 + tg.height, c0:c0 + tg.width] = points_to_dem(
                (pc.x[m], pc.y[m], pc.z[m]), grid=tg, max_edge_m=max_edge_m)[0]
    naive = naive.astype(np.float32).astype(float)
    assert not np.array_equal(naive, ref, equal_nan=True)
    for kw in ({}, {"executor": client}):
        s = build_dem_streamed(gap_laz, tmp_path / f"s{len(kw)}.tif", tile_size_m=25.0,
                             buffer_m=0.5, max_edge_m=max_edge_m, progress=False, cog=False,
                             **kw)
        got, g = read_raster(s.output)
        assert g == grid
        assert np.array_equal(got, ref, equal_nan=True)  # bit for bit (both float32 files)
        assert s.recomputed_partitions > 0  # some tile buffers had to grow


def test_interrupted_build_resumes_from_its_work_folder(tmp_path, laz, reference, monkeypatch):
    """Killed after 5 of 20 tiles: the rerun skips the spill pass and those tiles, and the
    raster still equals the untiled build; other parameters refuse the checkpoint."""
    import gisvis.batch.dem_streamed as DS
    from gisvis.errors import CheckpointError

    out = tmp_path / "r.tif"
    kw = dict(tile_size_m=25.0, progress=False, cog=False)
    calls = {"tiles": 0, "spills": 0}
    kill_after = [5]
    tile, spill = DS._dem_tile, DS._spill

    def counted_tile(*a, **k):
        calls["tiles"] += 1
        if calls["tiles"] > kill_after[0]:
            raise KeyboardInterrupt("killed")
        return tile(*a, **k)

    def counted_spill(*a, **k):
        calls["spills"] += 1
        return spill(*a, **k)
    monkeypatch.setattr(DS, "_spill", counted_spill)
    monkeypatch.setattr(DS, "_dem_tile", counted_tile)
    monkeypatch.setattr(DS, "_default_workers", lambda: 1)  # count the calls in this process
    with pytest.raises(KeyboardInterrupt):
        build_dem_streamed(laz, out, **kw)
    assert not out.exists() and work_dir_for(out).is_dir()
    with pytest.raises(CheckpointError, match="other parameters"):
        build_dem_streamed(laz, out, **{**kw, "res_m": 1.0})
    kill_after[0] = 10**9
    calls["tiles"] = 0
    s = build_dem_streamed(laz, out, **kw)
    assert calls == {"tiles": 15, "spills": 1}  # the spill pass ran once, 5 tiles were kept
    assert s.resumed_partitions == 5 and s.n_partitions == 20 and s.n_items == 60_000
    got, g = read_raster(out)
    assert g == reference[1]
    same(got, reference[0])
    assert not work_dir_for(out).exists()
    # resume=False starts afresh (spill pass and every tile again)
    kill_after[0] = 5
    calls["tiles"] = 0
    with pytest.raises(KeyboardInterrupt):
        build_dem_streamed(laz, tmp_path / "f.tif", **kw)
    kill_after[0] = 10**9
    calls.update(tiles=0, spills=0)
    s = build_dem_streamed(laz, tmp_path / "f.tif", resume=False, **kw)
    assert calls == {"tiles": 20, "spills": 1} and s.resumed_partitions == 0


@pytest.mark.parametrize("kw, option", [({"z_min": 1000.0}, "--z-min"),
                                        ({"classes": [9]}, "classes")])
def test_empty_after_filtering_leaves_nothing(tmp_path, laz, kw, option):
    """No point passes the filters: EmptyInputError naming the option; no GeoTIFF, no work
    folder (nothing to resume), for the streamed and the in-memory build alike."""
    from gisvis.errors import EmptyInputError

    for build in (build_dem_streamed, build_dem):
        out = tmp_path / f"{build.__name__}.tif"
        extra = {"progress": False} if build is build_dem_streamed else {"quiet": True}
        with pytest.raises(EmptyInputError, match=option):
            build(laz, out, **kw, **extra)
        assert not out.exists()
        assert not work_dir_for(out).exists()
        assert list(tmp_path.iterdir()) == []


def test_bucket_by_tile_matches_brute_force(rng):
    """Each point lands in exactly the tiles whose buffered bounds hold it (a loop over
    tiles with numpy as reference), once each, in input order within a tile."""
    from gisvis.batch import _kernels as K

    x0, y_top, tile_m, buf, nty, ntx = 1000.0, 5090.0, 25.0, 3.0, 4, 5
    x = rng.uniform(x0 - 5, x0 + ntx * tile_m + 5, 4000)  # some beyond the grid's edges
    y = rng.uniform(y_top - nty * tile_m - 5, y_top + 5, 4000)
    x[:40] = x0 + tile_m * rng.integers(0, ntx, 40) + buf  # exactly on a buffered edge
    z = rng.normal(size=x.size)
    off, xyz = K._bucket_by_tile(x, y, z, x0, y_top, tile_m, buf, nty, ntx)
    for ty in range(nty):
        for tx in range(ntx):
            lo = lambda v, n: np.clip(np.floor(v / tile_m), 0, n - 1)  # noqa: E731
            inx = (lo(x - buf - x0, ntx) <= tx) & (tx <= lo(x + buf - x0, ntx))
            iny = (lo(y_top - y - buf, nty) <= ty) & (ty <= lo(y_top - y + buf, nty))
            t = ty * ntx + tx
            ref = np.column_stack((x, y, z))[inx & iny]
            assert np.array_equal(xyz[off[t]:off[t + 1]], ref)
    assert off[-1] == len(xyz)


def test_forked_tile_workers_equal_one_process_and_reraise(tmp_path, laz, reference, monkeypatch):
    """The default in-process run spreads tiles over forked workers: same raster as one
    process; a tile failing in a worker is re-raised here, no GeoTIFF, work folder kept."""
    import gisvis.batch.dem_streamed as DS

    if DS._default_workers() < 2:
        pytest.skip("one CPU (or no fork): no forked tile workers")
    kw = dict(tile_size_m=25.0, progress=False, cog=False)
    s = build_dem_streamed(laz, tmp_path / "f.tif", **kw)
    assert s.n_workers >= 2 and len(s.worker_peak_rss_mb) >= 2  # tiles ran in other processes
    got, g = read_raster(tmp_path / "f.tif")
    assert g == reference[1]
    same(got, reference[0])
    tile = DS._dem_tile
    parent = __import__("os").getpid()

    def failing(item, *a, **k):
        if __import__("os").getpid() != parent and item[0][0] == 7:
            raise DegenerateGeometryError("tile 7 broke")
        return tile(item, *a, **k)
    monkeypatch.setattr(DS, "_dem_tile", failing)
    out = tmp_path / "x.tif"
    with pytest.raises(DegenerateGeometryError, match="tile 7 broke"):
        build_dem_streamed(laz, out, **kw)
    assert not out.exists() and work_dir_for(out).is_dir()
