"""Tests of gisvis.pointcloud against independent truth.

Truth comes from laspy's own arrays, PLY bytes packed by hand with ``struct``,
``np.savetxt`` text files, plain numpy masks, and the real Delft AHN3 tile.
"""

import logging
import struct

import laspy
import numpy as np
import pyproj
import pytest

from gisvis.errors import (
    CRSError,
    EmptyInputError,
    InputFormatError,
    InputNotFoundError,
    OutputExistsError,
    ParameterError,
)
from gisvis.pointcloud import (
    PointCloud,
    iter_point_chunks,
    read_header_bounds,
    read_points,
    write_las,
    write_ply,
)

RD = pyproj.CRS("EPSG:28992")


# --------------------------------------------------------------------------- fixture helpers


def make_las(path, n=5000, *, seed=0, crs=RD, point_format=6, classes=(1, 2, 6, 9)):
    """Write random points with laspy directly; return laspy's read-back (the truth)."""
    rng = np.random.default_rng(seed)
    version = "1.4" if point_format >= 6 else "1.2"
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([85000.0, 447000.0, 0.0])
    if crs is not None:
        header.add_crs(crs)
    las = laspy.LasData(header)
    if n:
        las.x = rng.uniform(84900, 85100, n)
        las.y = rng.uniform(447400, 447600, n)
        las.z = rng.uniform(-1, 30, n)
        las.classification = rng.choice(classes, n)
        nret = rng.integers(1, 4, n)
        las.number_of_returns = nret
        las.return_number = rng.integers(1, nret + 1)
    las.write(str(path))
    return laspy.read(str(path))


def ply_bytes(x, y, z, *, fmt="binary_little_endian", coord="double", rgb=None,
              normals=None, cls=None, faces=None, n_declared=None):
    """PLY file bytes assembled by hand (struct for binary, str formatting for ASCII)."""
    n = len(x) if n_declared is None else n_declared
    head = ["ply", f"format {fmt} 1.0", "comment made by test", f"element vertex {n}",
            f"property {coord} x", f"property {coord} y", f"property {coord} z"]
    if normals is not None:
        head += ["property float nx", "property float ny", "property float nz"]
    if rgb is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
    if cls is not None:
        head += ["property uchar classification"]
    if faces is not None:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    out = ("\n".join(head) + "\n").encode("ascii")
    c = "d" if coord == "double" else "f"
    if fmt == "ascii":
        rows = []
        for i in range(len(x)):
            vals = [repr(float(x[i])), repr(float(y[i])), repr(float(z[i]))]
            if normals is not None:
                vals += [repr(float(v)) for v in normals[i]]
            if rgb is not None:
                vals += [str(int(v)) for v in rgb[i]]
            if cls is not None:
                vals.append(str(int(cls[i])))
            rows.append(" ".join(vals))
        for f in faces or ():
            rows.append(" ".join(str(v) for v in (len(f), *f)))
        return out + ("\n".join(rows) + "\n").encode("ascii")
    e = "<" if fmt == "binary_little_endian" else ">"
    body = bytearray()
    for i in range(len(x)):
        body += struct.pack(e + c * 3, x[i], y[i], z[i])
        if normals is not None:
            body += struct.pack(e + "fff", *normals[i])
        if rgb is not None:
            body += struct.pack(e + "BBB", *rgb[i])
        if cls is not None:
            body += struct.pack(e + "B", cls[i])
    for f in faces or ():
        body += struct.pack(e + "B" + "i" * len(f), len(f), *f)
    return out + bytes(body)


def random_xyz(n=300, seed=1):
    rng = np.random.default_rng(seed)
    return (rng.uniform(84900, 85100, n), rng.uniform(447400, 447600, n), rng.uniform(-1, 30, n))


def files_in(folder):
    return sorted(p.name for p in folder.iterdir())


# --------------------------------------------------------------------------- PointCloud


def test_pointcloud_filter_bounds_len_match_numpy():
    x, y, z = random_xyz(100)
    cls = np.arange(100) % 3
    pc = PointCloud(x, y, z, "EPSG:28992", classification=cls, source="a.laz")
    assert len(pc) == 100
    assert pc.crs == RD
    assert pc.classification.dtype == np.uint8
    assert pc.bounds == (x.min(), y.min(), x.max(), y.max())
    mask = cls == 2
    sub = pc.filter(mask)
    np.testing.assert_array_equal(sub.x, x[mask])
    np.testing.assert_array_equal(sub.classification, cls[mask])
    assert sub.source == "a.laz" and sub.return_number is None
    assert len(pc) == 100  # input not mutated


def test_pointcloud_rejects_bad_arrays():
    with pytest.raises(ParameterError):
        PointCloud(np.zeros(3), np.zeros(2), np.zeros(3), RD)
    with pytest.raises(ParameterError, match="0..255"):
        PointCloud(np.zeros(2), np.zeros(2), np.zeros(2), RD, classification=[1, 300])
    with pytest.raises(CRSError):
        PointCloud(np.zeros(2), np.zeros(2), np.zeros(2), None)
    with pytest.raises(EmptyInputError):
        PointCloud(np.zeros(0), np.zeros(0), np.zeros(0), RD).bounds


# --------------------------------------------------------------------------- LAS / LAZ


@pytest.mark.parametrize("ext", ["las", "laz", "LAZ"])
@pytest.mark.parametrize("point_format", [1, 6])
def test_las_read_equals_laspy(tmp_path, ext, point_format):
    truth = make_las(tmp_path / f"a.{ext}", point_format=point_format)
    pc = read_points(tmp_path / f"a.{ext}")
    np.testing.assert_array_equal(pc.x, np.asarray(truth.x))
    np.testing.assert_array_equal(pc.y, np.asarray(truth.y))
    np.testing.assert_array_equal(pc.z, np.asarray(truth.z))
    np.testing.assert_array_equal(pc.classification, np.asarray(truth.classification))
    np.testing.assert_array_equal(pc.return_number, np.asarray(truth.return_number))
    assert pc.x.dtype == np.float64 and pc.classification.dtype == np.uint8
    # format 6 (LAS 1.4) stores a WKT VLR, format 1 (LAS 1.2) GeoTIFF GeoKeys
    assert pc.crs.to_epsg() == 28992
    assert pc.source == f"a.{ext}"


def test_las_class_filter_equals_numpy_mask(tmp_path):
    truth = make_las(tmp_path / "a.laz")
    mask = np.isin(np.asarray(truth.classification), [2, 9])
    pc = read_points(tmp_path / "a.laz", classes=[2, 9])
    np.testing.assert_array_equal(pc.x, np.asarray(truth.x)[mask])
    np.testing.assert_array_equal(pc.z, np.asarray(truth.z)[mask])
    assert set(np.unique(pc.classification)) == {2, 9}
    ground = read_points(tmp_path / "a.laz", classes=2)  # a single int works too
    assert len(ground) == int((np.asarray(truth.classification) == 2).sum())


def test_las_bounds_filter_equals_numpy_mask(tmp_path):
    truth = make_las(tmp_path / "a.las")
    b = (84950.0, 447450.0, 85020.5, 447530.25)
    x, y = np.asarray(truth.x), np.asarray(truth.y)
    mask = (x >= b[0]) & (x <= b[2]) & (y >= b[1]) & (y <= b[3])
    pc = read_points(tmp_path / "a.las", bounds=b, classes=[1, 6])
    mask &= np.isin(np.asarray(truth.classification), [1, 6])
    np.testing.assert_array_equal(pc.x, x[mask])
    np.testing.assert_array_equal(pc.y, y[mask])


@pytest.mark.parametrize("chunk_size", [1, 777, 5000, 10**6])
def test_las_chunks_concatenate_to_full_read(tmp_path, chunk_size):
    make_las(tmp_path / "a.laz", n=3000)
    full = read_points(tmp_path / "a.laz", classes=[2, 6], bounds=(84950, 447400, 85100, 447600))
    chunks = list(iter_point_chunks(tmp_path / "a.laz", chunk_size=chunk_size, classes=[2, 6],
                                    bounds=(84950, 447400, 85100, 447600)))
    assert all(len(c) <= chunk_size for c in chunks) and all(len(c) > 0 for c in chunks)
    for name in ("x", "y", "z", "classification", "return_number"):
        np.testing.assert_array_equal(np.concatenate([getattr(c, name) for c in chunks]),
                                      getattr(full, name))


def test_read_header_bounds_equals_laspy_header(tmp_path):
    truth = make_las(tmp_path / "a.laz")
    bounds, n, crs = read_header_bounds(tmp_path / "a.laz")
    assert n == len(truth.points) == truth.header.point_count
    assert bounds == (truth.header.mins[0], truth.header.mins[1],
                      truth.header.maxs[0], truth.header.maxs[1])
    x, y = np.asarray(truth.x), np.asarray(truth.y)
    np.testing.assert_allclose(bounds, (x.min(), y.min(), x.max(), y.max()), atol=1e-9)
    assert crs == RD


# --------------------------------------------------------------------------- CRS


def test_missing_crs_raises_with_hint(tmp_path):
    make_las(tmp_path / "a.laz", crs=None)
    for call in (lambda: read_points(tmp_path / "a.laz"),
                 lambda: read_header_bounds(tmp_path / "a.laz"),
                 lambda: iter_point_chunks(tmp_path / "a.laz")):
        with pytest.raises(CRSError) as ei:
            call()
        msg = str(ei.value)
        assert 'crs="EPSG:28992"' in msg and "--crs EPSG:28992" in msg and "a.laz" in msg


def test_explicit_crs_used_when_file_has_none(tmp_path):
    make_las(tmp_path / "a.laz", crs=None)
    assert read_points(tmp_path / "a.laz", crs="EPSG:28992").crs == RD
    assert read_points(tmp_path / "a.laz", crs=28992).crs == RD
    assert read_header_bounds(tmp_path / "a.laz", crs=RD)[2] == RD


def test_explicit_crs_wins_over_file_with_warning(tmp_path, caplog):
    make_las(tmp_path / "a.laz", crs=RD)
    with caplog.at_level(logging.WARNING, logger="gisvis.pointcloud"):
        pc = read_points(tmp_path / "a.laz", crs="EPSG:4326")
    assert pc.crs == pyproj.CRS("EPSG:4326")
    assert "differs" in caplog.text and "EPSG:28992" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="gisvis.pointcloud"):
        read_points(tmp_path / "a.laz", crs="EPSG:28992")  # same CRS: no warning
    assert caplog.text == ""


def test_bad_crs_argument(tmp_path):
    make_las(tmp_path / "a.laz", crs=None)
    with pytest.raises(CRSError):
        read_points(tmp_path / "a.laz", crs="EPSG:not-a-code")


# --------------------------------------------------------------------------- writers


@pytest.mark.parametrize("ext", ["las", "laz"])
def test_write_las_roundtrip_checked_with_laspy(tmp_path, ext):
    x, y, z = random_xyz(2000)
    rng = np.random.default_rng(3)
    cls = rng.choice([2, 6, 26, 200], 2000).astype(np.uint8)
    rn = rng.integers(1, 5, 2000).astype(np.uint8)
    pc = PointCloud(x, y, z, RD, classification=cls, return_number=rn)
    out = tmp_path / f"w.{ext}"
    write_las(out, pc)
    assert files_in(tmp_path) == [f"w.{ext}"]  # atomic: no leftover temp file
    las = laspy.read(str(out))
    assert las.header.point_format.id == 6
    assert las.header.parse_crs() == RD
    assert any(type(v).__name__ == "WktCoordinateSystemVlr" for v in las.header.vlrs)
    with laspy.open(str(out)) as r:
        assert r.header.are_points_compressed == (ext == "laz")
    for got, want in ((las.x, x), (las.y, y), (las.z, z)):
        np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=0.0005 + 1e-9)
    np.testing.assert_array_equal(np.asarray(las.classification), cls)
    np.testing.assert_array_equal(np.asarray(las.return_number), rn)
    back = read_points(out)
    np.testing.assert_array_equal(back.x, np.asarray(las.x))
    with pytest.raises(OutputExistsError):
        write_las(out, pc)
    write_las(out, pc.filter(slice(0, 10)), overwrite=True)
    assert len(read_points(out)) == 10


def test_write_las_rejects_bad_requests(tmp_path):
    pc = PointCloud(*random_xyz(10), RD)
    with pytest.raises(ParameterError):
        write_las(tmp_path / "a.ply", pc)
    with pytest.raises(EmptyInputError):
        write_las(tmp_path / "a.las", pc.filter(np.zeros(10, bool)))
    with pytest.raises(ParameterError, match="too large"):
        write_las(tmp_path / "b.las", PointCloud([0, 1e8], [0, 0], [0, 0], RD))
    assert files_in(tmp_path) == []


@pytest.mark.parametrize("binary", [True, False])
def test_write_ply_roundtrip_exact(tmp_path, binary):
    x, y, z = random_xyz(500)
    cls = (np.arange(500) % 7).astype(np.uint8)
    pc = PointCloud(x, y, z, RD, classification=cls)
    write_ply(tmp_path / "p.ply", pc, binary=binary)
    back = read_points(tmp_path / "p.ply", crs=RD)
    np.testing.assert_array_equal(back.x, x)
    np.testing.assert_array_equal(back.y, y)
    np.testing.assert_array_equal(back.z, z)
    np.testing.assert_array_equal(back.classification, cls)
    with pytest.raises(OutputExistsError):
        write_ply(tmp_path / "p.ply", pc, binary=binary)


# --------------------------------------------------------------------------- PLY


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
@pytest.mark.parametrize("coord", ["double", "float"])
def test_ply_zephyr_style_read(tmp_path, fmt, coord):
    # vertex x,y,z + normals + colours, then a face element that must be ignored
    x, y, z = random_xyz(200)
    rng = np.random.default_rng(5)
    normals = rng.normal(size=(200, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (200, 3))
    faces = [(0, 1, 2), (2, 3, 4), (5, 6, 7)]
    p = tmp_path / "zephyr.PLY"
    p.write_bytes(ply_bytes(x, y, z, fmt=fmt, coord=coord, normals=normals, rgb=rgb, faces=faces))
    pc = read_points(p, crs="EPSG:28992")
    want = [np.float32(a).astype(np.float64) if coord == "float" else a for a in (x, y, z)]
    if fmt == "ascii" and coord == "float":
        want = [x, y, z]  # the ASCII text holds the full float64 repr
    np.testing.assert_array_equal(pc.x, want[0])
    np.testing.assert_array_equal(pc.y, want[1])
    np.testing.assert_array_equal(pc.z, want[2])
    assert pc.classification is None and pc.crs == RD


def test_ply_ascii_equals_binary(tmp_path):
    x, y, z = random_xyz(300, seed=9)
    cls = (np.arange(300) % 3).astype(np.uint8)
    clouds = []
    for fmt in ("ascii", "binary_little_endian", "binary_big_endian"):
        p = tmp_path / f"{fmt}.ply"
        p.write_bytes(ply_bytes(x, y, z, fmt=fmt, cls=cls, faces=[(0, 1, 2)]))
        clouds.append(read_points(p, crs=RD, classes=[0, 2]))
    for other in clouds[1:]:
        np.testing.assert_array_equal(other.x, clouds[0].x)
        np.testing.assert_array_equal(other.z, clouds[0].z)
        np.testing.assert_array_equal(other.classification, clouds[0].classification)
    np.testing.assert_array_equal(clouds[0].x, x[np.isin(cls, [0, 2])])


def test_ply_needs_crs(tmp_path):
    p = tmp_path / "a.ply"
    p.write_bytes(ply_bytes(*random_xyz(5)))
    with pytest.raises(CRSError, match="EPSG:28992"):
        read_points(p)


@pytest.mark.parametrize("header", [
    b"plx\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n",
    b"ply\nformat binary_middle_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n",
    b"ply\nformat ascii 1.0\nelement vertex many\nproperty float x\nend_header\n",
    b"ply\nformat ascii 1.0\nelement vertex 1\nproperty flaot x\nproperty float y\n"
    b"property float z\nend_header\n",
    b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n",
    b"ply\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n",
    b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
    b"ply\nformat ascii 1.0\nbogus line\nend_header\n",
])
def test_ply_garbled_header(tmp_path, header):
    p = tmp_path / "bad.ply"
    p.write_bytes(header + b"1 2 3\n")
    with pytest.raises(InputFormatError, match="bad.ply"):
        read_points(p, crs=RD)


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
@pytest.mark.parametrize("with_faces", [False, True])
def test_ply_body_shorter_than_header(tmp_path, fmt, with_faces):
    x, y, z = random_xyz(50)
    faces = [(0, 1, 2)] * 60 if with_faces else None
    p = tmp_path / "short.ply"
    # declare 80 vertices but store 50 (faces, if any, follow the 50)
    p.write_bytes(ply_bytes(x, y, z, fmt=fmt, n_declared=80, faces=faces))
    with pytest.raises(InputFormatError, match="short.ply.*shorter"):
        read_points(p, crs=RD)


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_ply_mixed_polygon_faces_are_skipped(tmp_path, fmt):
    x, y, z = random_xyz(20)
    faces = [(0, 1, 2), (1, 2, 3, 4), (5, 6, 7, 8, 9), (3, 4, 5)]
    p = tmp_path / "mixed.ply"
    p.write_bytes(ply_bytes(x, y, z, fmt=fmt, faces=faces))
    np.testing.assert_array_equal(read_points(p, crs=RD).x, x)
    p.write_bytes(ply_bytes(x, y, z, fmt=fmt, faces=faces)[:-4])  # cut inside the faces
    with pytest.raises(InputFormatError, match="mixed.ply.*does not match"):
        read_points(p, crs=RD)


def test_ply_truncated_binary_body(tmp_path):
    data = ply_bytes(*random_xyz(100))
    p = tmp_path / "cut.ply"
    p.write_bytes(data[: len(data) - 5])
    with pytest.raises(InputFormatError, match="cut.ply.*99 whole vertices"):
        read_points(p, crs=RD)


def test_ply_nan_reported_not_dropped(tmp_path):
    x, y, z = random_xyz(40)
    z[[3, 7]] = np.nan
    x[10] = np.inf
    for fmt in ("binary_little_endian", "ascii"):
        p = tmp_path / f"nan_{fmt}.ply"
        p.write_bytes(ply_bytes(x, y, z, fmt=fmt))
        with pytest.raises(InputFormatError, match=r"3 point\(s\) have NaN or infinite.*point 3"):
            read_points(p, crs=RD)


# --------------------------------------------------------------------------- XYZ / CSV / TXT


def test_csv_with_header_and_class_column(tmp_path):
    x, y, z = random_xyz(100)
    cls = np.arange(100) % 4
    p = tmp_path / "pts.csv"
    np.savetxt(p, np.column_stack([cls, x, y, z]), delimiter=",", fmt=["%d"] + ["%.17g"] * 3,
               header="Classification,X,Y,Z", comments="")
    pc = read_points(p, crs=RD)  # header names found case-insensitively
    np.testing.assert_array_equal(pc.x, x)
    np.testing.assert_array_equal(pc.z, z)
    np.testing.assert_array_equal(pc.classification, cls)
    ground = read_points(p, crs=RD, classes=[2])
    np.testing.assert_array_equal(ground.y, y[cls == 2])


@pytest.mark.parametrize("delim", [";", " ", "\t", ","])
def test_text_delimiter_autodetected_no_header(tmp_path, delim):
    x, y, z = random_xyz(50)
    p = tmp_path / "pts.xyz"
    np.savetxt(p, np.column_stack([x, y, z, np.full(50, 7.0)]), delimiter=delim, fmt="%.17g")
    pc = read_points(p, crs=RD)
    np.testing.assert_array_equal(pc.x, x)
    np.testing.assert_array_equal(pc.y, y)
    np.testing.assert_array_equal(pc.z, z)
    assert pc.classification is None  # a 4th column is never assumed to be a class


def test_text_columns_by_index_and_name(tmp_path):
    x, y, z = random_xyz(30)
    other = np.arange(30.0)
    p = tmp_path / "pts.txt"
    np.savetxt(p, np.column_stack([other, z, y, x, other % 3]), fmt="%.17g",
               header="id height north east cls", comments="")
    by_name = read_points(p, crs=RD, columns={"x": "east", "y": "north", "z": "height",
                                                "classification": "CLS"})
    by_index = read_points(p, crs=RD, columns=(3, 2, 1, 4), skip_header=True)
    for pc in (by_name, by_index):
        np.testing.assert_array_equal(pc.x, x)
        np.testing.assert_array_equal(pc.y, y)
        np.testing.assert_array_equal(pc.z, z)
        np.testing.assert_array_equal(pc.classification, other % 3)
    with pytest.raises(InputFormatError, match="not in header"):
        read_points(p, crs=RD, columns={"x": "lon", "y": "north", "z": "height"})


def test_text_skip_header_lines_and_explicit_delimiter(tmp_path):
    p = tmp_path / "pts.csv"
    p.write_text("exported by tool v1\nx;y;z\n1,5;2,5;3\n")
    # decimal commas are not supported: explicit delimiter ';' + non-numeric -> clear error
    with pytest.raises(InputFormatError, match="pts.csv"):
        read_points(p, crs=RD, skip_header=2)
    p.write_text("exported by tool v1\nx;y;z\n1.5;2.5;3\n4;5;6\n")
    pc = read_points(p, crs=RD, skip_header=2, delimiter=";")
    np.testing.assert_array_equal(pc.x, [1.5, 4.0])
    np.testing.assert_array_equal(pc.z, [3.0, 6.0])


def test_text_chunks_concatenate_to_full_read(tmp_path):
    x, y, z = random_xyz(1000)
    p = tmp_path / "pts.xyz"
    np.savetxt(p, np.column_stack([x, y, z]), fmt="%.17g")
    chunks = list(iter_point_chunks(p, chunk_size=300, crs=RD))
    assert [len(c) for c in chunks] == [300, 300, 300, 100]
    np.testing.assert_array_equal(np.concatenate([c.x for c in chunks]), x)
    bounds, n, crs = read_header_bounds(p, crs=RD)
    assert n == 1000 and crs == RD
    assert bounds == (x.min(), y.min(), x.max(), y.max())


def test_csv_non_numeric_field(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("1,2,3\n4,abc,6\n7,8,9\n")
    with pytest.raises(InputFormatError, match="bad.csv.*abc"):
        read_points(p, crs=RD)
    p.write_text("1,2,3\n4,,6\n")
    with pytest.raises(InputFormatError, match="bad.csv"):
        read_points(p, crs=RD)


def test_csv_nan_and_inf_reported_with_count(tmp_path):
    p = tmp_path / "nan.csv"
    p.write_text("x,y,z\n1,2,3\n4,nan,6\n7,8,inf\n9,9,9\n")
    with pytest.raises(InputFormatError, match=r"nan.csv: 2 point\(s\) have NaN or infinite"):
        read_points(p, crs=RD)


def test_classes_on_file_without_classification(tmp_path):
    p = tmp_path / "pts.xyz"
    np.savetxt(p, np.column_stack(random_xyz(5)))
    with pytest.raises(ParameterError, match="no classification"):
        read_points(p, crs=RD, classes=[2])


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("ext", ["laz", "las"])
def test_truncated_las_raises_input_format_error(tmp_path, ext):
    p = tmp_path / f"cut.{ext}"
    make_las(p, n=20000)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFormatError, match=f"cut.{ext}"):
        read_points(p)
    with pytest.raises(InputFormatError, match=f"cut.{ext}"):
        list(iter_point_chunks(p, chunk_size=1000))
    p.write_bytes(data[:50])  # shorter than a LAS header
    with pytest.raises(InputFormatError, match=f"cut.{ext}"):
        read_points(p)


def test_truncated_las_on_record_boundary(tmp_path):
    # cut exactly between two point records: laspy alone would read fewer points quietly
    p = tmp_path / "cut.las"
    truth = make_las(p, n=1000)
    h = truth.header
    size = h.offset_to_point_data + 600 * h.point_format.size
    p.write_bytes(p.read_bytes()[:size])
    with pytest.raises(InputFormatError, match="cut.las.*1000"):
        read_points(p)


def test_not_a_las_file(tmp_path):
    p = tmp_path / "text.las"
    p.write_text("this is not a LAS file" * 50)
    with pytest.raises(InputFormatError, match="text.las"):
        read_points(p)


def test_empty_inputs(tmp_path):
    make_las(tmp_path / "zero.laz", n=0)
    with pytest.raises(EmptyInputError, match="zero.laz holds no points"):
        read_points(tmp_path / "zero.laz")
    make_las(tmp_path / "a.laz", classes=(1, 6))
    with pytest.raises(EmptyInputError, match=r"a.laz.*classes=\[2\]"):
        read_points(tmp_path / "a.laz", classes=[2])
    with pytest.raises(EmptyInputError, match="a.laz"):
        list(iter_point_chunks(tmp_path / "a.laz", classes=[2]))
    with pytest.raises(EmptyInputError, match="bounds"):
        read_points(tmp_path / "a.laz", bounds=(0, 0, 1, 1))
    (tmp_path / "e.xyz").write_text("")
    with pytest.raises(EmptyInputError, match="e.xyz"):
        read_points(tmp_path / "e.xyz", crs=RD)
    (tmp_path / "h.csv").write_text("x,y,z\n")
    with pytest.raises(EmptyInputError, match="h.csv"):
        read_points(tmp_path / "h.csv", crs=RD)
    (tmp_path / "e.ply").write_bytes(ply_bytes([], [], []))
    with pytest.raises(EmptyInputError, match="e.ply"):
        read_points(tmp_path / "e.ply", crs=RD)
    p = tmp_path / "c.csv"
    p.write_text("x,y,z,class\n1,2,3,1\n")
    with pytest.raises(EmptyInputError, match=r"classes present: \[1\]"):
        read_points(p, crs=RD, classes=[2])


def test_unknown_extension_and_missing_file(tmp_path):
    p = tmp_path / "pts.e57"
    p.write_bytes(b"x")
    with pytest.raises(InputFormatError, match="pts.e57.*unsupported"):
        read_points(p, crs=RD)
    missing = tmp_path / "nope.laz"
    with pytest.raises(InputNotFoundError, match="nope.laz"):
        read_points(missing)
    with pytest.raises(FileNotFoundError):  # also a built-in FileNotFoundError
        read_header_bounds(missing)
    with pytest.raises(InputNotFoundError):
        iter_point_chunks(missing)


def test_bad_parameters(tmp_path):
    make_las(tmp_path / "a.laz", n=10)
    with pytest.raises(ParameterError):
        read_points(tmp_path / "a.laz", bounds=(1, 1, 0, 0))
    with pytest.raises(ParameterError):
        read_points(tmp_path / "a.laz", classes=[-1])
    with pytest.raises(ParameterError):
        read_points(tmp_path / "a.laz", classes=[])
    with pytest.raises(ParameterError):
        iter_point_chunks(tmp_path / "a.laz", chunk_size=0)
    with pytest.raises(ParameterError):
        iter_point_chunks(tmp_path / "a.laz", chunk_sise=10)


# --------------------------------------------------------------------------- real data (Delft AHN3)


def test_delft_laz_real(delft_laz):
    with pytest.raises(CRSError, match="EPSG:28992"):
        read_points(delft_laz)
    pc = read_points(delft_laz, crs="EPSG:28992")
    assert len(pc) == 208_432
    xmin, ymin, xmax, ymax = pc.bounds
    assert 84808 <= xmin < xmax <= 85073 and 447412 <= ymin < ymax <= 447642
    assert set(np.unique(pc.classification).tolist()) <= {1, 2, 6, 9, 26}
    assert {1, 2, 6} <= set(np.unique(pc.classification).tolist())
    truth = laspy.read(str(delft_laz))
    np.testing.assert_array_equal(pc.z, np.asarray(truth.z))
    ground = read_points(delft_laz, crs=28992, classes=[2])
    assert len(ground) == int((np.asarray(truth.classification) == 2).sum())
    bounds, n, crs = read_header_bounds(delft_laz, crs="EPSG:28992")
    assert n == 208_432 and crs == RD
    np.testing.assert_allclose(bounds, pc.bounds, atol=1e-6)
    chunks = list(iter_point_chunks(delft_laz, chunk_size=50_000, crs=RD))
    assert len(chunks) == 5
    np.testing.assert_array_equal(np.concatenate([c.x for c in chunks]), pc.x)


@pytest.mark.parametrize("point_format", [6, 7, 8, 9, 10])
@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_las14_point_formats_from_real_points(delft_laz, tmp_path, point_format, ext):
    # LAS 1.4 point formats 6-10 (RGB, NIR, waveform packets) written by laspy from the real
    # AHN3 points, with the classes only LAS 1.4 stores (18 high noise, 64+ user classes) and
    # return numbers above 7; the truth is laspy's own read-back
    src = laspy.read(str(delft_laz))
    n = 30_000
    hdr = laspy.LasHeader(version="1.4", point_format=point_format)
    hdr.scales, hdr.offsets = src.header.scales, src.header.offsets
    hdr.add_crs(RD)
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = src.x[:n], src.y[:n], src.z[:n]
    cls = np.asarray(src.classification[:n]).copy()
    cls[::97], cls[::101] = 18, 77
    las.classification = cls
    rn = np.random.default_rng(0).integers(1, 16, n)
    las.number_of_returns, las.return_number = np.full(n, 15), rn
    if "red" in las.point_format.dimension_names:
        las.red = np.arange(n) % 65536
    path = tmp_path / f"pf{point_format}{ext}"
    las.write(str(path))
    truth = laspy.read(str(path))
    got = read_points(path)
    assert got.crs.equals(RD)
    assert np.array_equal(got.x, truth.x) and np.array_equal(got.z, truth.z)
    assert np.array_equal(got.classification, truth.classification)
    assert np.array_equal(got.return_number, truth.return_number)
    assert (got.classification == 18).sum() == (cls == 18).sum()
    win = (85010.0, 447420.0, 85050.0, 447470.0)
    part = read_points(path, bounds=win)
    m = (truth.x >= win[0]) & (truth.x <= win[2]) & (truth.y >= win[1]) & (truth.y <= win[3])
    assert np.array_equal(part.x, np.asarray(truth.x)[m])


@pytest.mark.parametrize("value", ["-1e300", "1e10", "4e9"])
def test_absurd_coordinate_in_text_is_an_error(delft_laz, tmp_path, value):
    # issue #21 fuzz: a z of -1e300 in an XYZ file of the real points was accepted
    src = laspy.read(str(delft_laz))
    xyz = np.column_stack((src.x[:2000], src.y[:2000], src.z[:2000]))
    lines = [f"{a:.3f} {b:.3f} {c:.3f}" for a, b, c in xyz]
    lines[1890] = lines[1890].rsplit(" ", 1)[0] + " " + value
    p = tmp_path / "pts.xyz"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match="no CRS on Earth"):
        read_points(p, crs=RD)
    lines[1890] = lines[1890].rsplit(" ", 1)[0] + " 12.5"
    p.write_text("\n".join(lines) + "\n")
    assert len(read_points(p, crs=RD)) == 2000
