"""COPC (Cloud Optimized Point Cloud) window reads: only the octree nodes a window meets.

A COPC file is a LAZ 1.4 file whose variable-size chunks are the nodes of an octree, with a
hierarchy (EVLR ``copc``/1000) giving each node's key, byte range and point count.  A
window read walks the hierarchy (laspy's ``load_octree_for_query``: a few kB of pages) and
decompresses only the nodes whose cube meets the window, one node at a time (lazrs), so a
window costs its nodes, not the file.

The hierarchy is trusted no more than a LAZ chunk table (:mod:`gisvis.pointcloud._laz`):
before any node is decompressed, every node's byte range must lie inside the compressed
data, its byte size be positive, and the point counts of all nodes add up to the header's;
the nodes to read must fit the memory budget.  A node that fails to decompress, or whose
points fall outside its cube, is a corrupt node: an :class:`~gisvis.errors.InputFormatError`
naming its key and byte range.
"""

from __future__ import annotations

import os

import numpy as np

from gisvis.errors import InputFormatError
from gisvis.pointcloud import _laz

_MAX_POINTS_PER_BYTE = 1000  # no LAZ chunk packs more (the first point alone is raw)


def is_copc(header) -> bool:
    """True when the first VLR is the COPC info VLR (``copc``/1), as the spec requires."""
    vlrs = list(header.vlrs)
    return bool(vlrs) and (vlrs[0].user_id, vlrs[0].record_id) == ("copc", 1)


def _nodes(path, f, header, bounds):
    """(all nodes, nodes meeting ``bounds``) of the hierarchy, checked against the file."""
    from laspy.copc import Bounds, CopcReader, load_octree_for_query

    try:
        with _laz.quiet_laspy():
            reader = CopcReader(f, close_fd=False)
            every = load_octree_for_query(f, reader.copc_info, reader.root_page)
    except _laz.NOT_OURS:
        raise
    except BaseException as exc:  # LaspyException, struct.error, ValueError, lazrs panics
        raise InputFormatError(f"{path}: corrupt COPC hierarchy ({exc})") from None
    size = os.path.getsize(path)
    first = int(header.offset_to_point_data) + 8
    total = 0
    for nd in every:
        if nd.point_count == 0:
            continue
        end = nd.offset + nd.byte_size
        if (nd.point_count < 0 or nd.byte_size <= 0 or nd.offset < first or end > size
                or nd.point_count > nd.byte_size * _MAX_POINTS_PER_BYTE):
            raise InputFormatError(
                f"{path}: COPC node {_key(nd)} is corrupt: {nd.point_count} points in bytes "
                f"{nd.offset}..{end} (compressed data spans {first}..{size})")
        total += nd.point_count
    if total != int(header.point_count):
        raise InputFormatError(
            f"{path}: the header point count disagrees with the COPC hierarchy: header says "
            f"{int(header.point_count)} points, the octree nodes hold {total}")
    b = Bounds(np.asarray(bounds[:2], np.float64), np.asarray(bounds[2:], np.float64))
    b = b.ensure_3d(np.asarray(header.mins), np.asarray(header.maxs))
    root = load_octree_for_query(f, reader.copc_info, reader.root_page, query_bounds=b)
    return reader, [nd for nd in root if nd.point_count > 0]


def _key(nd) -> str:
    k = nd.key
    return f"{k.level}-{k.x}-{k.y}-{k.z}"


def iter_window(path, header, bounds, chunk_size):
    """Yield laspy point records of the COPC nodes that meet ``bounds``.

    Parameters
    ----------
    path : pathlib.Path
    header : laspy.LasHeader
        The file's header (already checked by :func:`gisvis.pointcloud._laz.check_layout`).
    bounds : (xmin, ymin, xmax, ymax)
        The window; the caller keeps the points inside it (nodes overlap its edges).
    chunk_size : int
        Points per yielded record, about (whole nodes are gathered up to it).

    Yields
    ------
    laspy.ScaleAwarePointRecord
    """
    import lazrs
    from laspy import PackedPointRecord, ScaleAwarePointRecord

    with open(path, "rb") as f:
        reader, nodes = _nodes(path, f, header, bounds)
        need = sum(nd.point_count for nd in nodes) * (_laz.BYTES_PER_POINT
                                                      + header.point_format.size)
        if need > _laz.memory_budget_bytes():
            raise InputFormatError(
                f"{path}: the COPC window holds {sum(nd.point_count for nd in nodes)} points, "
                "over the memory budget; pass a smaller bounds= (--bounds)")
        vlr = bytes(reader.laszip_vlr.record_data)
        size = header.point_format.size
        tol = np.abs(np.asarray(header.scales, np.float64))
        group = []
        for i, nd in enumerate(sorted(nodes, key=lambda n: n.offset)):
            f.seek(nd.offset)
            raw = f.read(nd.byte_size)
            out = np.zeros(nd.point_count * size, np.uint8)
            try:
                lazrs.decompress_points_with_chunk_table(
                    raw, vlr, out, [(nd.point_count, nd.byte_size)],
                    reader.decompression_selection)
            except _laz.NOT_OURS:
                raise
            except BaseException as exc:  # LazrsError or a panic: not what the node says
                raise InputFormatError(
                    f"{path}: COPC node {_key(nd)} (bytes {nd.offset}..{nd.offset + nd.byte_size})"
                    f" is corrupt ({exc})") from None
            rec = PackedPointRecord.from_buffer(out, header.point_format)
            pts = ScaleAwarePointRecord(rec.array, rec.point_format, header.scales,
                                        header.offsets)
            lo, hi = nd.bounds.mins, nd.bounds.maxs
            for a, c in enumerate((pts.x, pts.y, pts.z)):
                c = np.asarray(c)
                if c.size and (c.min() < lo[a] - tol[a] or c.max() > hi[a] + tol[a]):
                    raise InputFormatError(
                        f"{path}: COPC node {_key(nd)} is corrupt: its points leave the node's "
                        f"cube ({'xyz'[a]} {c.min():.3f}..{c.max():.3f}, cube "
                        f"{lo[a]:.3f}..{hi[a]:.3f})")
            group.append(pts)
            if sum(len(p) for p in group) >= chunk_size or i + 1 == len(nodes):
                yield _cat(group, header)
                group = []


def _cat(records, header):
    from laspy import ScaleAwarePointRecord

    if len(records) == 1:
        return records[0]
    arr = np.concatenate([r.array for r in records])
    return ScaleAwarePointRecord(arr, records[0].point_format, header.scales, header.offsets)
