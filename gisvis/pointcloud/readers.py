"""Point-cloud input: LAS/LAZ (1.0-1.4, point formats 0-10), COPC, PLY and XYZ/CSV/TXT
into one :class:`PointCloud`.

Every reader is vectorised (laspy, ``numpy.fromfile``/``numpy.loadtxt``); no
per-point Python loops.  The CRS comes from the file or from ``crs=`` and is
never guessed.  Bad input raises a specific :mod:`gisvis.errors` exception that
names the file.

LAS/LAZ headers are checked against the file before anything is decompressed
(:mod:`gisvis.pointcloud._laz`: chunk table, sizes, scales, a memory budget), and
points are decompressed in bounded chunks, so a corrupt file is an error, never
an abort.  ``bounds=`` on a COPC file reads only the octree nodes it meets
(:mod:`gisvis.pointcloud._copc`); ``filters=`` applies
:mod:`gisvis.pointcloud.filters` while reading.
"""

from __future__ import annotations

import logging
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyproj

from gisvis.errors import (
    CRSError,
    EmptyInputError,
    GisvisError,
    InputFormatError,
    InputNotFoundError,
    ParameterError,
)
from gisvis.grid import to_crs
from gisvis.pointcloud import _copc, _laz
from gisvis.provenance import atomic_output

__all__ = [
    "PointCloud",
    "read_points",
    "iter_point_chunks",
    "read_header_bounds",
    "write_las",
    "write_ply",
    "SUPPORTED_EXTENSIONS",
]

logger = logging.getLogger(__name__)

_LAS_EXT = (".las", ".laz")
_PLY_EXT = (".ply",)
_TEXT_EXT = (".xyz", ".csv", ".txt")
SUPPORTED_EXTENSIONS = _LAS_EXT + _PLY_EXT + _TEXT_EXT

_CRS_HINT = 'pass one with crs="EPSG:28992" in Python or --crs EPSG:28992 on the CLI'


# --------------------------------------------------------------------------- data model


@dataclass
class PointCloud:
    """A georeferenced set of 3D points.

    Parameters
    ----------
    x, y, z : ndarray, shape (N,)
        Coordinates in the units of ``crs`` (converted to float64).
    crs : pyproj.CRS
        Coordinate reference system (anything :func:`gisvis.grid.to_crs`
        accepts is converted).
    classification : ndarray of uint8, shape (N,), optional
        ASPRS class codes (2 = ground, 6 = building...), None when the source
        has none.
    return_number : ndarray of uint8, shape (N,), optional
        Return number (1 = first), None when the source has none.
    source : str
        Name of the file the points came from.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    crs: pyproj.CRS
    classification: np.ndarray | None = None
    return_number: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        self.x = np.asarray(self.x, dtype=np.float64).reshape(-1)
        self.y = np.asarray(self.y, dtype=np.float64).reshape(-1)
        self.z = np.asarray(self.z, dtype=np.float64).reshape(-1)
        n = self.x.shape[0]
        if self.y.shape[0] != n or self.z.shape[0] != n:
            raise ParameterError(
                f"x, y, z must have equal lengths, got {n}, {self.y.shape[0]}, {self.z.shape[0]}")
        self.crs = to_crs(self.crs)
        self.classification = _as_uint8(self.classification, n, "classification")
        self.return_number = _as_uint8(self.return_number, n, "return_number")

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def filter(self, mask) -> "PointCloud":
        """A new cloud holding the points selected by ``mask``.

        Parameters
        ----------
        mask : ndarray of bool, shape (N,), integer index array, or slice
            Points to keep.

        Returns
        -------
        PointCloud
            The selected points (copies; views for a slice); ``self`` is not
            modified.
        """
        if not isinstance(mask, slice):
            mask = np.asarray(mask)
        if isinstance(mask, np.ndarray) and mask.dtype == bool and mask.shape != self.x.shape:
            raise ParameterError(f"mask has shape {mask.shape}, cloud has {len(self)} points")
        return PointCloud(
            self.x[mask], self.y[mask], self.z[mask], self.crs,
            None if self.classification is None else self.classification[mask],
            None if self.return_number is None else self.return_number[mask],
            self.source,
        )

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the points.

        Raises
        ------
        EmptyInputError
            If the cloud has no points.
        """
        if len(self) == 0:
            raise EmptyInputError(f"point cloud {self.source!r} has no points; it has no bounds")
        return (float(self.x.min()), float(self.y.min()), float(self.x.max()), float(self.y.max()))


def _as_uint8(a, n, name):
    if a is None:
        return None
    a = np.asarray(a).reshape(-1)
    if a.shape[0] != n:
        raise ParameterError(f"{name} has {a.shape[0]} values, cloud has {n} points")
    if a.dtype == np.uint8:
        return a
    if a.size and (not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 255
                   or not np.all(a == np.round(a))):
        raise ParameterError(f"{name} must hold integers 0..255")
    return a.astype(np.uint8)


def _concat(parts: list[PointCloud], crs, source) -> PointCloud:
    if len(parts) == 1:
        return parts[0]

    def cat(name):
        arrs = [getattr(p, name) for p in parts]
        return None if arrs[0] is None else np.concatenate(arrs)

    return PointCloud(cat("x"), cat("y"), cat("z"), crs, cat("classification"),
                      cat("return_number"), source)


# --------------------------------------------------------------------------- validation helpers


def _check_path(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise InputNotFoundError(f"point cloud file {path} does not exist")
    if not path.is_file():
        raise InputNotFoundError(f"point cloud path {path} is not a file")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise InputFormatError(
            f"{path}: unsupported point cloud extension {path.suffix!r}; "
            f"supported: {', '.join(SUPPORTED_EXTENSIONS)}")
    return path


def _check_classes(classes):
    if classes is None:
        return None
    if np.isscalar(classes):
        classes = [classes]
    try:
        arr = np.asarray(list(classes))
    except TypeError:
        raise ParameterError(f"classes must be a list of integers or None, got {classes!r}") from None
    if arr.size == 0:
        raise ParameterError("classes=[] selects nothing; pass None to keep all classes")
    if arr.dtype.kind not in "iu" or arr.min() < 0 or arr.max() > 255:
        raise ParameterError(f"classes must be integers 0..255, got {list(classes)!r}")
    return arr.astype(np.uint8)


def _check_bounds(bounds):
    if bounds is None:
        return None
    try:
        b = tuple(float(v) for v in bounds)
    except (TypeError, ValueError):
        raise ParameterError(f"bounds must be (xmin, ymin, xmax, ymax), got {bounds!r}") from None
    if len(b) != 4 or not all(np.isfinite(b)) or b[0] > b[2] or b[1] > b[3]:
        raise ParameterError(f"bounds must be finite (xmin, ymin, xmax, ymax) with min <= max, "
                             f"got {bounds!r}")
    return b


def _resolve_crs(file_crs, arg_crs, path) -> pyproj.CRS:
    """The argument wins over the file (with a logged warning when they differ)."""
    if arg_crs is not None:
        crs = to_crs(arg_crs)
        if file_crs is not None and not crs.equals(file_crs):
            logger.warning("%s: file CRS %s differs from crs argument %s; using the argument",
                           path, _crs_name(file_crs), _crs_name(crs))
        return crs
    if file_crs is None:
        raise CRSError(f"{path} has no CRS in its header; {_CRS_HINT}")
    return file_crs


def _crs_name(crs) -> str:
    epsg = crs.to_epsg()
    return f"EPSG:{epsg}" if epsg else crs.name


# No coordinate on Earth in any CRS reaches this: ECEF is within 6.4e6 m, projected
# eastings/northings within about 2e7 m (7e7 US feet); beyond it a value is corrupt.
_MAX_ABS_COORD = 1e9


def _check_finite(path, x, y, z, row_offset=0):
    """InputFormatError on NaN, inf or absurd coordinates; returns ``[(min, max)] * 3``.

    The fast path is six reductions (a NaN or inf shows in the min or max); the masks
    that locate the first bad point are built only when there is one.
    """
    if x.size == 0:
        return []
    ext = [(float(a.min()), float(a.max())) for a in (x, y, z)]
    if all(-_MAX_ABS_COORD <= lo <= hi <= _MAX_ABS_COORD for lo, hi in ext):
        return ext  # (comparisons with NaN are False, so NaN takes the slow path)
    bad = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z))
    if bad.any():
        idx = np.flatnonzero(bad)
        raise InputFormatError(
            f"{path}: {idx.size} point(s) have NaN or infinite coordinates "
            f"(first at point {int(idx[0]) + row_offset}); clean the file first")
    big = (np.abs(x) > _MAX_ABS_COORD) | (np.abs(y) > _MAX_ABS_COORD) | \
        (np.abs(z) > _MAX_ABS_COORD)
    if big.any():
        idx = np.flatnonzero(big)
        i = int(idx[0])
        raise InputFormatError(
            f"{path}: {idx.size} point(s) have coordinates beyond +-{_MAX_ABS_COORD:g}, "
            f"which no CRS on Earth has (first at point {i + row_offset}: "
            f"{float(x[i]):g}, {float(y[i]):g}, {float(z[i]):g}); the file is corrupt")
    return ext


def _select(cloud: PointCloud, classes, bounds, path) -> PointCloud:
    mask = None
    if classes is not None:
        if cloud.classification is None:
            raise ParameterError(
                f"classes={classes.tolist()} given but {path} has no classification; "
                "pass classes=None")
        mask = np.isin(cloud.classification, classes)
    if bounds is not None:
        xmin, ymin, xmax, ymax = bounds
        inside = (cloud.x >= xmin) & (cloud.x <= xmax) & (cloud.y >= ymin) & (cloud.y <= ymax)
        mask = inside if mask is None else mask & inside
    return cloud if mask is None else cloud.filter(mask)


def _empty_error(path, n_total, classes, bounds, present=None):
    if n_total == 0:
        return EmptyInputError(f"{path} holds no points")
    why = []
    if classes is not None:
        why.append(f"classes={classes.tolist()}")
    if bounds is not None:
        why.append(f"bounds={bounds}")
    msg = f"{path}: no points left after filtering by {' and '.join(why)}"
    if present is not None:
        msg += f" (classes present: {sorted(int(c) for c in present)})"
    return EmptyInputError(msg)


# --------------------------------------------------------------------------- LAS / LAZ

_LAS_READ_CHUNK = 4_000_000


def _las_file_crs(header, path, arg_crs):
    try:
        return header.parse_crs()
    except Exception as exc:  # pyproj or laspy errors on a garbled VLR
        why = str(exc)
        why = why if len(why) <= 160 else why[:80] + " ... " + why[-60:]  # pyproj quotes the WKT
        if arg_crs is None:
            raise CRSError(f"{path}: cannot parse the CRS stored in the file ({why}); "
                           f"{_CRS_HINT}") from None
        logger.warning("%s: cannot parse the file CRS (%s); using the crs argument", path, why)
        return None


def _open_las(path, whole_read=False):
    """laspy's reader, after the header was checked against the file (see :mod:`._laz`)."""
    import laspy

    _laz.check_layout(path, _laz.read_header(path), whole_read=whole_read)
    try:
        with _laz.quiet_laspy():
            return laspy.open(path)
    except (GisvisError, *_laz.NOT_OURS):
        raise
    except BaseException as exc:  # lazrs panics are BaseExceptions
        raise InputFormatError(f"{path}: not a readable LAS/LAZ file ({exc})") from None


def _las_points_to_cloud(pts, crs, source) -> PointCloud:
    names = set(pts.point_format.dimension_names)
    cls = np.asarray(pts.classification, dtype=np.uint8) if "classification" in names else None
    rn = np.asarray(pts.return_number, dtype=np.uint8) if "return_number" in names else None
    return PointCloud(np.asarray(pts.x, dtype=np.float64), np.asarray(pts.y, dtype=np.float64),
                      np.asarray(pts.z, dtype=np.float64), crs, cls, rn, source)


def _iter_las(path, chunk_size, crs, classes, bounds, whole_read=False, filters=None):
    """Yield filtered chunks (possibly empty) of a LAS/LAZ file, checking the count.

    ``filters`` (a :class:`~gisvis.pointcloud.filters.PointFilters`) applies its
    point-local filters to each chunk after ``classes`` and ``bounds``.
    """
    reader = _open_las(path, whole_read)
    with reader, _laz.quiet_laspy():
        header = reader.header
        out_crs = _resolve_crs(_las_file_crs(header, path, crs), crs, path)
        n_total = int(header.point_count)
        if n_total == 0:
            raise EmptyInputError(f"{path} holds no points")
        if bounds is not None:
            # header extent disjoint from the request: nothing to read
            hx0, hy0 = header.mins[:2]
            hx1, hy1 = header.maxs[:2]
            if hx0 > bounds[2] or hx1 < bounds[0] or hy0 > bounds[3] or hy1 < bounds[1]:
                return
        # COPC: a window decompresses only the octree nodes it meets
        window_only = bounds is not None and _copc.is_copc(header)
        source = (_copc.iter_window(path, header, bounds, chunk_size) if window_only
                  else reader.chunk_iterator(chunk_size))
        n_read = 0
        try:
            for pts in source:
                if len(pts) == 0:
                    break
                cloud = _las_points_to_cloud(pts, out_crs, path.name)
                ext = _check_finite(path, cloud.x, cloud.y, cloud.z, n_read)
                _check_in_header_box(path, header, cloud, ext, n_read)
                n_read += len(pts)
                cloud = _select(cloud, classes, bounds, path)
                yield cloud if filters is None else filters.apply_local(cloud)
        except (GisvisError, *_laz.NOT_OURS):
            raise
        except BaseException as exc:  # ValueError, LazrsError, EOFError, lazrs panics...
            raise InputFormatError(
                f"{path}: LAS/LAZ data is corrupt or truncated after {n_read} of {n_total} "
                f"points ({type(exc).__name__}: {exc})") from None
        if n_read != n_total and not window_only:
            raise InputFormatError(
                f"{path}: LAS/LAZ file is truncated: header says {n_total} points, "
                f"only {n_read} could be read")


def _check_in_header_box(path, header, cloud, ext, row_offset):
    """Points outside the header's min/max box: corrupt data (a flipped byte in a LAZ chunk
    decodes to garbage without any error) or a stale header, which would also put the
    points outside a grid built from the header extent."""
    if len(cloud) == 0:
        return
    mins = np.asarray(header.mins, dtype=np.float64)
    maxs = np.asarray(header.maxs, dtype=np.float64)
    # some writers round the header box to the coordinate resolution: allow 10 steps
    tol = 10 * np.abs(np.asarray(header.scales, dtype=np.float64)) + 1e-9 * np.abs(maxs - mins)
    for i, c in enumerate((cloud.x, cloud.y, cloud.z)):
        if mins[i] - tol[i] <= ext[i][0] and ext[i][1] <= maxs[i] + tol[i]:
            continue  # the chunk's extent (from _check_finite) is inside
        out = (c < mins[i] - tol[i]) | (c > maxs[i] + tol[i])
        if out.any():
            k = int(np.flatnonzero(out)[0])
            raise InputFormatError(
                f"{path}: point {k + row_offset} has {'xyz'[i]} = {float(c[k]):.10g}, outside "
                f"the header's range {float(mins[i]):.10g}..{float(maxs[i]):.10g} "
                f"({int(out.sum())} such points in this chunk); the data is corrupt or the "
                "header stale (rewrite it, e.g. with laspy or pdal translate)")


# --------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_MAX_HEADER = 1 << 20
_CLASS_NAMES = ("classification", "scalar_classification", "class")


def _parse_ply_header(path):
    """Return (format, elements, header_bytes, header_lines).

    ``elements`` is a list of ``(name, count, [(prop_name, type or ('list', ct, it))])``.
    """
    with open(path, "rb") as f:
        head = f.read(_PLY_MAX_HEADER)
    if not head.startswith(b"ply"):
        raise InputFormatError(f"{path}: not a PLY file (does not start with 'ply')")
    m = re.search(rb"end_header[ \t]*\r?\n", head)
    if m is None:
        raise InputFormatError(f"{path}: garbled PLY header (no 'end_header' line)")
    header_bytes = m.end()
    try:
        text = head[:header_bytes].decode("ascii")
    except UnicodeDecodeError:
        raise InputFormatError(f"{path}: garbled PLY header (non-ASCII bytes)") from None
    lines = text.splitlines()
    fmt = None
    elements = []
    for lineno, line in enumerate(lines[1:-1], start=2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        bad = f"{path}: garbled PLY header at line {lineno}: {line.strip()!r}"
        if tok[0] == "format":
            if len(tok) != 3 or tok[1] not in _PLY_FORMATS:
                raise InputFormatError(bad)
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise InputFormatError(bad)
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise InputFormatError(bad + " (property before any element)")
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise InputFormatError(bad)
                elements[-1][2].append((tok[4], ("list", _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise InputFormatError(bad)
        else:
            raise InputFormatError(bad)
    if fmt is None:
        raise InputFormatError(f"{path}: garbled PLY header (no 'format' line)")
    return fmt, elements, header_bytes, len(lines)


def _read_ply(path):
    fmt, elements, header_bytes, header_lines = _parse_ply_header(path)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise InputFormatError(f"{path}: PLY header has no 'vertex' element")
    vi = names.index("vertex")
    _, n, props = elements[vi]
    pnames = [p[0] for p in props]
    lower = [p.lower() for p in pnames]
    for c in ("x", "y", "z"):
        if c not in pnames:
            raise InputFormatError(f"{path}: PLY vertex element has no '{c}' property")
    if any(isinstance(p[1], tuple) for p in props):
        raise InputFormatError(f"{path}: PLY vertex element with list properties is not supported")
    cls_name = next((pnames[lower.index(c)] for c in _CLASS_NAMES if c in lower), None)

    if fmt == "ascii":
        # each element row is one line, so earlier elements are skipped by line count
        skip = header_lines + sum(e[1] for e in elements[:vi])
        cols = [pnames.index("x"), pnames.index("y"), pnames.index("z")]
        if cls_name is not None:
            cols.append(pnames.index(cls_name))
        try:
            with open(path, "r", encoding="ascii", errors="strict") as f:
                for _ in range(skip):
                    f.readline()
                data = np.loadtxt(f, dtype=np.float64, max_rows=n, usecols=cols,
                                  comments=None, ndmin=2) if n else np.empty((0, len(cols)))
        except (ValueError, UnicodeDecodeError) as exc:
            raise InputFormatError(f"{path}: bad PLY vertex data ({exc})") from None
        if data.shape[0] == n and vi + 1 < len(elements):
            # later elements (faces) would be read as vertices if vertex rows were missing
            need = sum(e[1] for e in elements)
            have = _count_lines(path, header_bytes)
            if have < need:
                raise InputFormatError(
                    f"{path}: PLY body is shorter than the header says: {need} element rows "
                    f"declared, {have} lines found")
        if data.shape[0] != n:
            raise InputFormatError(
                f"{path}: PLY body is shorter than the header says: {n} vertices declared, "
                f"{data.shape[0]} found")
        x, y, z = data[:, 0], data[:, 1], data[:, 2]
        cls = data[:, 3] if cls_name is not None else None
    else:
        order = _PLY_FORMATS[fmt]
        offset = header_bytes
        for ename, count, eprops in elements[:vi]:
            if any(isinstance(p[1], tuple) for p in eprops):
                raise InputFormatError(
                    f"{path}: binary PLY element {ename!r} with list properties before "
                    "'vertex' is not supported")
            offset += count * np.dtype([(p[0], order + p[1]) for p in eprops]).itemsize
        dtype = np.dtype([(p[0], order + p[1]) for p in props])
        need = offset + n * dtype.itemsize
        size = os.path.getsize(path)
        if size < need:
            have = max(size - offset, 0) // dtype.itemsize
            raise InputFormatError(
                f"{path}: PLY body is shorter than the header says: {n} vertices declared "
                f"({need} bytes needed), file has {size} bytes ({have} whole vertices)")
        if vi + 1 < len(elements):
            _check_binary_tail(path, order, elements[vi + 1:], need, size)
        rec = np.fromfile(path, dtype=dtype, count=n, offset=offset)
        x, y, z = rec["x"], rec["y"], rec["z"]
        cls = rec[cls_name] if cls_name is not None else None
    x = x.astype(np.float64)
    y = y.astype(np.float64)
    z = z.astype(np.float64)
    if cls is not None:
        cls = _class_column(cls, path, cls_name)
    return x, y, z, cls, None


def _check_binary_tail(path, order, elements, start, size):
    """Walk the elements after 'vertex' (faces...) and check they end at the file end.

    A vertex block shorter than declared shifts the faces, which then cannot
    end exactly at the end of the file.  Uniform lists (all triangles) are
    checked vectorised; mixed polygon lists fall back to a per-row walk.
    """
    pos = start
    with open(path, "rb") as f:
        for ename, count, eprops in elements:
            if not any(isinstance(p[1], tuple) for p in eprops):
                pos += count * np.dtype([(p[0], order + p[1]) for p in eprops]).itemsize
                continue
            if count == 0:
                continue
            if len(eprops) == 1:
                _, ct, it = eprops[0][1]
                cs, isz = np.dtype(ct).itemsize, np.dtype(it).itemsize
                if pos + cs > size:
                    pos += cs
                    break
                f.seek(pos)
                k = int(np.frombuffer(f.read(cs), dtype=order + ct)[0])
                row = cs + k * isz
                end = pos + count * row
                if k >= 0 and end <= size:
                    mm = np.memmap(path, dtype=np.uint8, mode="r", offset=pos, shape=(count * row,))
                    counts = mm.reshape(count, row)[:, :cs].copy().view(order + ct).ravel()
                    del mm
                    if np.all(counts == k):
                        pos = end
                        continue
            pos = _walk_rows(f, order, count, eprops, pos, size)
            if pos > size:
                break
    tail = size - pos
    ok = tail == 0
    if 0 < tail <= 2:  # some writers end the file with a newline
        with open(path, "rb") as f:
            f.seek(pos)
            ok = f.read().strip() == b""
    if not ok:
        raise InputFormatError(
            f"{path}: PLY body does not match the header: the declared elements need "
            f"{pos} bytes, the file has {size} (body shorter than the header says, "
            "or corrupt)")


def _walk_rows(f, order, count, eprops, pos, size):
    for _ in range(count):
        for _, t in eprops:
            if isinstance(t, tuple):
                _, ct, it = t
                cs = np.dtype(ct).itemsize
                if pos + cs > size:
                    return pos + cs
                f.seek(pos)
                k = int(np.frombuffer(f.read(cs), dtype=order + ct)[0])
                if k < 0:
                    return size + 1
                pos += cs + k * np.dtype(it).itemsize
            else:
                pos += np.dtype(t).itemsize
            if pos > size:
                return pos
    return pos


def _count_lines(path, offset, block=1 << 22) -> int:
    n = 0
    last = b"\n"
    with open(path, "rb") as f:
        f.seek(offset)
        for buf in iter(lambda: f.read(block), b""):
            n += buf.count(b"\n")
            last = buf[-1:]
    return n + (last != b"\n")


def _class_column(values, path, name):
    v = np.asarray(values)
    if v.size and (not np.all(np.isfinite(v)) or v.min() < 0 or v.max() > 255
                   or not np.all(v == np.round(v))):
        raise InputFormatError(f"{path}: column {name!r} must hold integer classes 0..255")
    return v.astype(np.uint8)


# --------------------------------------------------------------------------- XYZ / CSV / TXT

_TEXT_COLUMN_KEYS = ("x", "y", "z", "classification", "return_number")
_HEADER_ALIASES = {
    "x": ("x", "//x", "easting", "e"),
    "y": ("y", "northing", "n"),
    "z": ("z", "height", "elevation", "h"),
    "classification": _CLASS_NAMES,
    "return_number": ("return_number", "returnnumber", "return"),
}


def _is_numeric_row(fields) -> bool:
    try:
        [float(t) for t in fields]
    except ValueError:
        return False
    return True


def _split(line, delim):
    return [t.strip().strip('"').strip("'") for t in line.strip().split(delim)]


def _sniff_text(path, skip_header, delimiter):
    """Return (delimiter, header names or None, lines to skip, has content).

    Reads only the first lines of the file.
    """
    if not (skip_header is None or isinstance(skip_header, bool)
            or (isinstance(skip_header, (int, np.integer)) and skip_header >= 0)):
        raise ParameterError(f"skip_header must be None, a bool or an int >= 0, got {skip_header!r}")
    fixed = None if skip_header is None or isinstance(skip_header, bool) else int(skip_header)
    lines = []
    content = []  # indices of lines that are neither blank nor '#' comments
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        for line in f:
            lines.append(line)
            s = line.strip()
            if s and not s.startswith("#"):
                content.append(len(lines) - 1)
            # enough: a header candidate and one data line past any fixed skip
            if len(content) >= 2 and (fixed is None or len(lines) > fixed):
                break
    if not content:
        return None, None, 0, False
    first = content[0]
    if fixed is None:
        if skip_header is None:
            has_header = not _is_numeric_row(lines[first].replace(";", " ").replace(",", " ").split())
        else:
            has_header = skip_header
        header_idx = first if has_header else None
        skip = first + 1 if has_header else 0
    else:
        skip = fixed
        header_idx = fixed - 1 if fixed > 0 else None
        if header_idx is not None and _is_numeric_row(
                lines[header_idx].replace(";", " ").replace(",", " ").split()):
            header_idx = None
    data_idx = next((i for i in content if i >= skip), None)
    sniff_line = lines[data_idx] if data_idx is not None else lines[first]
    if delimiter is not None:
        delim = None if delimiter.strip() == "" or delimiter == "whitespace" else delimiter
    elif ";" in sniff_line:
        delim = ";"
    elif "," in sniff_line:
        delim = ","
    else:
        delim = None  # any run of whitespace
    names = None
    if header_idx is not None:
        names = [t.lower() for t in _split(lines[header_idx].lstrip("#"), delim)]
    return delim, names, skip, True


def _resolve_columns(columns, names, path):
    """Map x/y/z/classification/return_number to 0-based column indices."""
    if columns is None:
        if names is None:
            return {"x": 0, "y": 1, "z": 2}
        out = {}
        for key, aliases in _HEADER_ALIASES.items():
            hit = next((names.index(a) for a in aliases if a in names), None)
            if hit is not None:
                out[key] = hit
        missing = [k for k in ("x", "y", "z") if k not in out]
        if missing:
            raise InputFormatError(
                f"{path}: cannot find column(s) {missing} in header {names}; "
                "pass columns={'x': ..., 'y': ..., 'z': ...}")
        return out
    if not isinstance(columns, dict):
        columns = list(columns)
        if len(columns) not in (3, 4):
            raise ParameterError("columns must be a dict or a sequence (x, y, z[, classification])")
        columns = dict(zip(_TEXT_COLUMN_KEYS, columns))
    unknown = set(columns) - set(_TEXT_COLUMN_KEYS)
    if unknown:
        raise ParameterError(f"unknown column key(s) {sorted(unknown)}; allowed {_TEXT_COLUMN_KEYS}")
    for k in ("x", "y", "z"):
        if k not in columns:
            raise ParameterError(f"columns must name '{k}'")
    out = {}
    for key, col in columns.items():
        if col is None:
            continue
        if isinstance(col, str):
            if names is None:
                raise ParameterError(
                    f"column name {col!r} given but {path} has no header row; use indices")
            if col.lower() not in names:
                raise InputFormatError(f"{path}: column {col!r} not in header {names}")
            out[key] = names.index(col.lower())
        elif isinstance(col, (int, np.integer)) and not isinstance(col, bool) and col >= 0:
            out[key] = int(col)
        else:
            raise ParameterError(f"column for {key!r} must be a name or an index >= 0, got {col!r}")
    return out


def _read_text(path, columns, delimiter, skip_header):
    delim, names, skip, has_content = _sniff_text(path, skip_header, delimiter)
    if not has_content:
        return (np.empty(0),) * 3 + (None, None)
    cols = _resolve_columns(columns, names, path)
    keys = list(cols)
    usecols = [cols[k] for k in keys]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            data = np.loadtxt(path, dtype=np.float64, delimiter=delim, skiprows=skip,
                              usecols=usecols, comments="#", ndmin=2, encoding="utf-8")
    except ValueError as exc:
        raise InputFormatError(f"{path}: non-numeric or missing value ({exc})") from None
    except UnicodeDecodeError as exc:
        raise InputFormatError(f"{path}: not a text file ({exc})") from None
    get = {k: data[:, i] for i, k in enumerate(keys)}
    cls = get.get("classification")
    rn = get.get("return_number")
    if cls is not None:
        cls = _class_column(cls, path, "classification")
    if rn is not None:
        rn = _class_column(rn, path, "return_number")
    return get["x"], get["y"], get["z"], cls, rn


# --------------------------------------------------------------------------- public API


def _read_other(path, crs, columns, delimiter, skip_header) -> PointCloud:
    """Read a PLY or text file whole, check it and attach the CRS."""
    out_crs = _resolve_crs(None, crs, path)
    if path.suffix.lower() in _PLY_EXT:
        x, y, z, cls, rn = _read_ply(path)
    else:
        x, y, z, cls, rn = _read_text(path, columns, delimiter, skip_header)
    if x.size == 0:
        raise EmptyInputError(f"{path} holds no points")
    _check_finite(path, x, y, z)
    return PointCloud(x, y, z, out_crs, cls, rn, path.name)


def read_points(path, *, crs=None, classes=None, columns=None, delimiter=None,
                skip_header=None, bounds=None, filters=None) -> PointCloud:
    """Read a point cloud file.

    Parameters
    ----------
    path : path-like
        ``.las``, ``.laz``, ``.ply`` (ASCII or binary), ``.xyz``, ``.csv`` or
        ``.txt`` (case-insensitive).
    crs : str, int or pyproj.CRS, optional
        CRS of the coordinates.  Required when the file stores none (PLY and
        text files never do); overrides the file's CRS (with a logged warning
        when they differ).
    classes : sequence of int, optional
        Keep only points of these ASPRS classes (``[2]`` = bare earth).  None
        keeps all.  The file must have a classification.
    columns : dict or sequence, optional
        Text files only: ``{"x": 0, "y": 1, "z": 2, "classification": 3}``
        with 0-based indices or header names; a sequence ``(x, y, z[, cls])``
        also works.  Default: header names x/y/z (and classification) when
        there is a header row, else columns 0, 1, 2.
    delimiter : str, optional
        Text files only; default sniffs the first line: ``;`` then ``,``
        else whitespace.
    skip_header : None, bool or int, optional
        Text files only.  None detects a non-numeric first row as a header;
        True/False forces it; an int skips that many lines (the last skipped
        line must be the header if columns are given by name).
    bounds : (xmin, ymin, xmax, ymax), optional
        Keep only points with ``xmin <= x <= xmax`` and ``ymin <= y <= ymax``.  A COPC
        file decompresses only the octree nodes that meet the window.
    filters : gisvis.pointcloud.filters.PointFilters, optional
        Noise classes, height window and statistical outliers
        (:mod:`gisvis.pointcloud.filters`), applied after ``classes`` and ``bounds``; the
        point-local ones chunk by chunk while reading.  Its ``report`` counts what each
        removed.

    Returns
    -------
    PointCloud

    Raises
    ------
    InputNotFoundError
        The file does not exist.
    InputFormatError
        Unknown extension, corrupt/truncated file, non-numeric values, NaN or
        infinite coordinates.
    EmptyInputError
        No points, or none left after filtering by ``classes``/``bounds``/``filters``.
    CRSError
        Neither the file nor ``crs`` gives a CRS.
    ParameterError
        Bad ``classes``, ``bounds``, ``columns`` or ``filters``; ``classes`` on a file
        without classification.
    """
    path = _check_path(path)
    classes = _check_classes(classes)
    bounds = _check_bounds(bounds)
    _check_filters(filters)
    if path.suffix.lower() in _LAS_EXT:
        parts = [c for c in _iter_las(path, _LAS_READ_CHUNK, crs, classes, bounds,
                                      whole_read=bounds is None, filters=filters) if len(c)]
        if not parts:
            if filters is not None:
                filters.check_not_empty(path)
            with _open_las(path) as r:
                n_total = int(r.header.point_count)
            raise _empty_error(path, n_total, classes, bounds)
        out = _concat(parts, parts[0].crs, path.name)
    else:
        cloud = _read_other(path, crs, columns, delimiter, skip_header)
        out = _select(cloud, classes, bounds, path)
        if len(out) == 0:
            present = None if cloud.classification is None else np.unique(cloud.classification)
            raise _empty_error(path, len(cloud), classes, bounds, present)
        if filters is not None:
            out = filters.apply_local(out)
    if filters is not None:
        if len(out):
            out = filters.apply_outliers(out)
        filters.check_not_empty(path)
    return out


def _check_filters(filters):
    from gisvis.pointcloud.filters import PointFilters

    if filters is not None and not isinstance(filters, PointFilters):
        raise ParameterError(f"filters must be a gisvis.pointcloud.filters.PointFilters or "
                             f"None, got {type(filters).__name__}")


def iter_point_chunks(path, *, chunk_size=1_000_000, crs=None, classes=None, **kw):
    """Yield a point cloud in chunks, streaming LAS/LAZ files.

    LAS/LAZ are read ``chunk_size`` points at a time (laspy's chunk iterator),
    so files larger than memory can be processed.  Other formats are read
    once and yielded in slices.  Empty chunks (after filtering) are skipped.

    Parameters
    ----------
    path : path-like
        As in :func:`read_points`.
    chunk_size : int
        Points read per chunk (> 0).
    crs, classes
        As in :func:`read_points`.
    **kw
        ``bounds``, ``filters`` (its point-local filters only: noise classes and
        height window) and, for text files, ``columns``, ``delimiter``,
        ``skip_header`` (see :func:`read_points`).

    Yields
    ------
    PointCloud
        Non-empty chunks, in file order; concatenated they equal
        :func:`read_points` with the same arguments.

    Raises
    ------
    EmptyInputError
        When no chunk has any point.  Other errors as :func:`read_points`.
    """
    unknown = set(kw) - {"bounds", "columns", "delimiter", "skip_header", "filters"}
    if unknown:
        raise ParameterError(f"unknown keyword(s) for iter_point_chunks: {sorted(unknown)}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size <= 0:
        raise ParameterError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    # fail at call time (not at first next()) on a missing file, bad options or no CRS
    path = _check_path(path)
    classes_ = _check_classes(classes)
    bounds = _check_bounds(kw.get("bounds"))
    filters = kw.pop("filters", None)
    _check_filters(filters)
    if filters is not None and filters.needs_whole_cloud:
        raise ParameterError("the statistical outlier filter (outlier_k, --outlier-k) needs "
                             "the whole cloud in memory; it cannot run on a streamed read "
                             "(tile_size_m, --streamed)")
    if path.suffix.lower() in _LAS_EXT:
        with _open_las(path) as r:
            _resolve_crs(_las_file_crs(r.header, path, crs), crs, path)
        return _iter_las_nonempty(path, int(chunk_size), crs, classes_, bounds, filters)
    _resolve_crs(None, crs, path)
    return _iter_slices(path, int(chunk_size), crs, classes, kw, filters)


def _iter_las_nonempty(path, chunk_size, crs, classes, bounds, filters):
    n_yielded = 0
    for part in _iter_las(path, chunk_size, crs, classes, bounds, filters=filters):
        if len(part):
            n_yielded += len(part)
            yield part
    if n_yielded == 0:
        if filters is not None:
            filters.check_not_empty(path)
        with _open_las(path) as r:
            n_total = int(r.header.point_count)
        raise _empty_error(path, n_total, classes, bounds)


def _iter_slices(path, chunk_size, crs, classes, kw, filters):
    cloud = read_points(path, crs=crs, classes=classes, filters=filters, **kw)
    for start in range(0, len(cloud), chunk_size):
        yield cloud.filter(slice(start, start + chunk_size))


def read_header_bounds(path, crs=None, bounds=None, **kw):
    """Extent, point count and CRS of a point cloud file, cheaply.

    LAS/LAZ answer from the header without reading points; other formats are
    read in full.

    Parameters
    ----------
    path : path-like
        As in :func:`read_points`.
    crs : str, int or pyproj.CRS, optional
        As in :func:`read_points`.
    bounds : (xmin, ymin, xmax, ymax), optional
        A window: the extent returned is the file's clipped to it.
    **kw
        Text-file options (``columns``, ``delimiter``, ``skip_header``).

    Returns
    -------
    bounds : tuple of float
        ``(xmin, ymin, xmax, ymax)``.
    n_points : int
    crs : pyproj.CRS

    Raises
    ------
    CRSError, EmptyInputError, InputFormatError, InputNotFoundError
        ``EmptyInputError`` also when ``bounds`` misses the file's extent.
    ParameterError
        Bad ``bounds``.
    """
    path = _check_path(path)
    window = _check_bounds(bounds)
    if path.suffix.lower() in _LAS_EXT:
        with _open_las(path) as r:
            h = r.header
            out_crs = _resolve_crs(_las_file_crs(h, path, crs), crs, path)
            n = int(h.point_count)
            if n == 0:
                raise EmptyInputError(f"{path} holds no points")
            mins, maxs = h.mins, h.maxs
        ext = (float(mins[0]), float(mins[1]), float(maxs[0]), float(maxs[1]))
    else:
        cloud = read_points(path, crs=crs, **kw)
        ext, n, out_crs = cloud.bounds, len(cloud), cloud.crs
    if window is not None:
        clipped = (max(ext[0], window[0]), max(ext[1], window[1]),
                   min(ext[2], window[2]), min(ext[3], window[3]))
        if clipped[0] > clipped[2] or clipped[1] > clipped[3]:
            raise EmptyInputError(
                f"{path}: bounds {list(window)} miss the file's extent "
                f"{[round(v, 3) for v in ext]}; pass a window that overlaps it (--bounds)")
        ext = clipped
    return ext, n, out_crs


def write_las(path, cloud: PointCloud, *, overwrite=False, scale=0.001):
    """Write a cloud to LAS 1.4 / point format 6 (``.las``) or LAZ (``.laz``).

    The CRS is stored as a WKT VLR.  Coordinates are quantised to ``scale``
    (the LAS integer encoding), so they round-trip to within ``scale / 2``.

    Parameters
    ----------
    path : path-like
        Output ``.las`` or ``.laz``; compression follows the extension.
    cloud : PointCloud
        Points to write; classification and return number are kept when
        present (return number 1 otherwise; number of returns is set to the
        return number, the least value LAS allows).
    overwrite : bool
        Replace an existing file.
    scale : float
        Coordinate resolution in CRS units (default 1 mm).

    Raises
    ------
    ParameterError
        Wrong extension, bad ``scale``, or coordinates that do not fit LAS
        32-bit integers at this scale.
    EmptyInputError
        ``cloud`` has no points.
    OutputExistsError, OutputWriteError
    """
    import laspy

    path = Path(path)
    if path.suffix.lower() not in _LAS_EXT:
        raise ParameterError(f"{path}: write_las needs a .las or .laz extension")
    if not (np.isfinite(scale) and scale > 0):
        raise ParameterError(f"scale must be > 0, got {scale!r}")
    if len(cloud) == 0:
        raise EmptyInputError(f"cannot write an empty point cloud to {path}")
    _check_finite(path, cloud.x, cloud.y, cloud.z)
    coords = (cloud.x, cloud.y, cloud.z)
    offsets = [float(np.floor(c.min())) for c in coords]
    ints = []
    for c, off, name in zip(coords, offsets, "xyz"):
        q = np.round((c - off) / scale)
        if q.max() > np.iinfo(np.int32).max:
            raise ParameterError(
                f"{name} range {c.max() - c.min():.6g} too large for LAS at scale {scale}")
        ints.append(q.astype(np.int32))
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([scale] * 3)
    header.offsets = np.array(offsets)
    header.add_crs(cloud.crs)
    las = laspy.LasData(header)
    las.X, las.Y, las.Z = ints
    if cloud.classification is not None:
        las.classification = cloud.classification
    rn = cloud.return_number if cloud.return_number is not None else np.ones(len(cloud), np.uint8)
    if rn.size and rn.max() > 15:
        raise ParameterError("return_number above 15 cannot be stored in LAS point format 6")
    las.return_number = rn
    las.number_of_returns = np.maximum(rn, 1)
    with atomic_output(path, overwrite) as tmp:
        las.write(str(tmp), do_compress=path.suffix.lower() == ".laz")
    return path


def write_ply(path, cloud: PointCloud, *, binary=True, overwrite=False):
    """Write a cloud as PLY (x, y, z as double, classification as uchar).

    Parameters
    ----------
    path : path-like
        Output ``.ply``.
    cloud : PointCloud
    binary : bool
        Binary little-endian when True, ASCII (``%.17g``, exact) otherwise.
    overwrite : bool
        Replace an existing file.

    Notes
    -----
    PLY stores no CRS; pass ``crs=`` when reading it back.
    """
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise ParameterError(f"{path}: write_ply needs a .ply extension")
    fields = [("x", "f8"), ("y", "f8"), ("z", "f8")]
    if cloud.classification is not None:
        fields.append(("classification", "u1"))
    fmt = "binary_little_endian" if binary else "ascii"
    ply_type = {"f8": "double", "u1": "uchar"}
    head = ["ply", f"format {fmt} 1.0", f"comment gisvis crs {_crs_name(cloud.crs)}",
            f"element vertex {len(cloud)}"]
    head += [f"property {ply_type[t]} {n}" for n, t in fields]
    head.append("end_header")
    header = ("\n".join(head) + "\n").encode("ascii")
    with atomic_output(path, overwrite) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            if binary:
                rec = np.empty(len(cloud), dtype=[(n, "<" + t) for n, t in fields])
                rec["x"], rec["y"], rec["z"] = cloud.x, cloud.y, cloud.z
                if cloud.classification is not None:
                    rec["classification"] = cloud.classification
                rec.tofile(f)
            else:
                cols = [cloud.x, cloud.y, cloud.z]
                fmts = ["%.17g"] * 3
                if cloud.classification is not None:
                    cols.append(cloud.classification)
                    fmts.append("%d")
                np.savetxt(f, np.column_stack(cols), fmt=fmts, delimiter=" ")
    return path
