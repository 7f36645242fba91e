"""COPC reads (gisvis.pointcloud._copc) on a COPC file made from the real AHN3 points.

laspy cannot write COPC and PDAL/untwine are not installed, so tests/helpers/copc_writer.py
assembles one from the COPC 1.0 spec.  The truth is laspy's own reader: ``laspy.read`` for
the whole file and ``laspy.CopcReader`` for its octree.  That a window decompresses only the
nodes it meets is shown by corrupting a node outside the window: the window read still
works, a whole read fails.
"""

import struct

import laspy
import numpy as np
import pyproj
import pytest
from copc_writer import write_copc  # tests/helpers

from gisvis.errors import InputFormatError
from gisvis.pointcloud import iter_point_chunks, read_header_bounds, read_points

RD = pyproj.CRS("EPSG:28992")
WINDOW = (85010.0, 447420.0, 85050.0, 447470.0)


@pytest.fixture(scope="module")
def copc(delft_laz, tmp_path_factory):
    src = laspy.read(str(delft_laz))
    path = tmp_path_factory.mktemp("copc") / "ahn3.copc.laz"
    nodes = write_copc(path, src.x, src.y, src.z, src.classification,
                       scales=src.header.scales, offsets=np.array([85000.0, 447000.0, 0.0]),
                       wkt=RD.to_wkt(), max_level=3)
    return path, nodes


def _inside(x, y, b):
    return (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3])


def _node_box(key, reader):
    from laspy.copc import VoxelKey

    k = VoxelKey()
    k.level, k.x, k.y, k.z = key
    info = reader.copc_info
    root = laspy.copc.Bounds(info.center - info.halfsize, info.center + info.halfsize)
    return k.bounds(root)


def test_the_file_is_copc_for_laspy(copc, delft_laz):
    path, nodes = copc
    with laspy.CopcReader.open(str(path)) as r:
        assert len(r.query()) == 208_432 == sum(v[2] for v in nodes.values())
    assert len(nodes) > 20


def test_whole_read_equals_laspy(copc):
    path, _ = copc
    truth = laspy.read(str(path))
    got = read_points(path)
    assert got.crs.equals(RD) and len(got) == len(truth)
    assert np.array_equal(got.x, truth.x) and np.array_equal(got.classification,
                                                              truth.classification)


def test_window_equals_laspy_copc_query_and_numpy_mask(copc):
    path, _ = copc
    truth = laspy.read(str(path))
    m = _inside(np.asarray(truth.x), np.asarray(truth.y), WINDOW)
    got = read_points(path, bounds=WINDOW)
    key = np.lexsort((got.z, got.y, got.x))
    want = np.lexsort((truth.z[m], truth.y[m], truth.x[m]))
    assert np.array_equal(got.x[key], np.asarray(truth.x)[m][want])
    assert np.array_equal(got.z[key], np.asarray(truth.z)[m][want])
    with laspy.CopcReader.open(str(path)) as r:
        q = r.query(bounds=laspy.copc.Bounds(np.array(WINDOW[:2]), np.array(WINDOW[2:])))
    assert len(q) == len(got)
    chunks = list(iter_point_chunks(path, bounds=WINDOW, chunk_size=5000))
    assert sum(len(c) for c in chunks) == len(got)
    ext, n, crs = read_header_bounds(path, bounds=WINDOW)
    assert ext == pytest.approx(WINDOW) and n == len(truth)


def _far_and_near_nodes(path, nodes):
    """A deepest node whose cube misses the window, and one inside it."""
    with laspy.CopcReader.open(str(path)) as r:
        deep = max(k[0] for k in nodes)
        far = near = None
        for k in sorted(nodes):
            if k[0] != deep:
                continue
            b = _node_box(k, r)
            misses = b.mins[0] > WINDOW[2] or b.maxs[0] < WINDOW[0] or \
                b.mins[1] > WINDOW[3] or b.maxs[1] < WINDOW[1]
            within = b.mins[0] >= WINDOW[0] and b.maxs[0] <= WINDOW[2] and \
                b.mins[1] >= WINDOW[1] and b.maxs[1] <= WINDOW[3]
            if misses and far is None:
                far = k
            if not misses and near is None and nodes[k][2] > 50:
                near = k
    assert far is not None and near is not None
    return far, near


def _corrupt(path, tmp_path, offset, size, name):
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(0)
    a = offset + size // 3
    data[a:a + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
    out = tmp_path / name
    out.write_bytes(bytes(data))
    return out


def test_window_reads_only_its_nodes(copc, tmp_path):
    path, nodes = copc
    far, near = _far_and_near_nodes(path, nodes)
    bad = _corrupt(path, tmp_path, nodes[far][0], nodes[far][1], "far.copc.laz")
    good = read_points(path, bounds=WINDOW)
    got = read_points(bad, bounds=WINDOW)  # the corrupt node is never decompressed
    assert np.array_equal(np.sort(got.x), np.sort(good.x))
    with pytest.raises(InputFormatError):
        read_points(bad)


def test_corrupt_node_in_the_window(copc, tmp_path):
    path, nodes = copc
    _, near = _far_and_near_nodes(path, nodes)
    bad = _corrupt(path, tmp_path, nodes[near][0], nodes[near][1], "near.copc.laz")
    with pytest.raises(InputFormatError, match="COPC node .* corrupt|corrupt"):
        read_points(bad, bounds=WINDOW)


def _hierarchy_entry_at(path, key):
    """File offset of ``key``'s 32-byte hierarchy entry (COPC spec: key, offset, size, count)."""
    data = path.read_bytes()
    with laspy.CopcReader.open(str(path)) as r:
        at = r.copc_info.hierarchy_root_offset
        size = r.copc_info.hierarchy_root_size
    for i in range(at, at + size, 32):
        if struct.unpack_from("<iiii", data, i) == key:
            return i
    raise AssertionError(key)


@pytest.mark.parametrize("field,value,match", [
    ("count", 10 ** 9, "corrupt"), ("count", 7, "disagrees"),
    ("offset", 10 ** 12, "corrupt"), ("size", -5, "corrupt")])
def test_corrupt_hierarchy_entry(copc, tmp_path, field, value, match):
    path, nodes = copc
    _, near = _far_and_near_nodes(path, nodes)
    i = _hierarchy_entry_at(path, near)
    pos, fmt = {"offset": (i + 16, "<Q"), "size": (i + 24, "<i"), "count": (i + 28, "<i")}[field]
    data = bytearray(path.read_bytes())
    data[pos:pos + struct.calcsize(fmt)] = struct.pack(fmt, value)
    bad = tmp_path / "hier.copc.laz"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputFormatError, match=match):
        read_points(bad, bounds=WINDOW)


def test_dem_build_on_a_copc_window(copc, tmp_path):
    from gisvis.dem import build_dem, points_to_dem
    from gisvis.io.raster import open_raster_grid, read_raster

    path, _ = copc
    out = build_dem(path, tmp_path / "w.tif", res_m=0.5, bounds=WINDOW, quiet=True)
    grid, _ = open_raster_grid(out)
    truth = laspy.read(str(path))
    x, y, z = np.asarray(truth.x), np.asarray(truth.y), np.asarray(truth.z)
    m = _inside(x, y, WINDOW)
    want, _ = points_to_dem(np.column_stack((x[m], y[m], z[m])), grid=grid, crs=RD)
    got = read_raster(out)[0]
    assert np.array_equal(got, want.astype(np.float32).astype(np.float64), equal_nan=True)
