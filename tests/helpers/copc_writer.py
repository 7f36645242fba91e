"""A small COPC writer for tests, from the COPC 1.0 specification (copc.io).

laspy reads COPC but does not write it, and PDAL/untwine are not installed here, so the
test files are assembled byte by byte: a LAS 1.4 header (point format 6, 375 bytes), the
``copc`` info VLR first (160 bytes), the LASzip VLR (variable-size chunks) and a WKT CRS
VLR; then one LAZ chunk per octree node (lazrs compresses them); the LAZ chunk table; and
the hierarchy EVLR (``copc``/1000): one 32-byte entry (key D, X, Y, Z; offset; byte size;
point count) per node.  Points go to levels 0-``max_level`` at random (4x as many per level
down, as on a surface), each into the node whose cube holds it; a node whose children have points gets at least one point itself, so
every node on a path from the root is in the hierarchy.
"""

import struct

import lazrs
import numpy as np

_HEADER_SIZE = 375
_VLR_HEADER = 54
_EVLR_HEADER = 60
_PF = 6
_RECORD = 30  # point format 6


def _pack_points(x, y, z, cls, scales, offsets):
    rec = np.zeros(x.size, dtype=[("X", "<i4"), ("Y", "<i4"), ("Z", "<i4"),
                                  ("intensity", "<u2"), ("returns", "u1"), ("flags", "u1"),
                                  ("classification", "u1"), ("user_data", "u1"),
                                  ("scan_angle", "<i2"), ("point_source_id", "<u2"),
                                  ("gps_time", "<f8")])
    assert rec.dtype.itemsize == _RECORD
    rec["X"] = np.round((x - offsets[0]) / scales[0])
    rec["Y"] = np.round((y - offsets[1]) / scales[1])
    rec["Z"] = np.round((z - offsets[2]) / scales[2])
    rec["returns"] = 1 | (1 << 4)  # return 1 of 1
    rec["classification"] = cls
    rec["gps_time"] = np.arange(x.size, dtype=np.float64)
    return rec


def _vlr(user, record_id, data, description=b""):
    return (struct.pack("<H16sHH32s", 0, user.encode(), record_id, len(data), description)
            + data)


def _assign_nodes(x, y, z, center, half, max_level, rng):
    """Octree key (level, i, j, k) of every point."""
    # as a real COPC (a surface: 4x the points per level down), the root holds few
    w = 4.0 ** np.arange(max_level + 1)
    level = rng.choice(max_level + 1, x.size, p=w / w.sum())
    keys = np.empty((x.size, 4), np.int64)
    lo = center - half
    for lev in range(max_level + 1):
        m = level == lev
        side = 2 * half / 2 ** lev
        for a, c in enumerate((x, y, z)):
            keys[m, a + 1] = np.clip(np.floor((c[m] - lo[a]) / side), 0, 2 ** lev - 1)
        keys[m, 0] = lev
    # every ancestor of a non-empty node holds a point: promote one child point upwards
    for lev in range(max_level, 0, -1):
        present = {tuple(k) for k in keys[keys[:, 0] == lev - 1]}
        for i in np.flatnonzero(keys[:, 0] == lev):
            parent = (lev - 1, *(keys[i, 1:] >> 1))
            if parent not in present:
                keys[i] = parent
                present.add(parent)
    return keys


def write_copc(path, x, y, z, cls, *, scales, offsets, wkt, max_level=2, seed=0):
    """Write a COPC file; return ``{key: (offset, byte_size, point_count)}`` of its nodes.

    The points are stored node after node (``key`` order), so the file's point order is not
    the input's; compare as sets or sort.
    """
    x, y, z = (np.asarray(a, np.float64) for a in (x, y, z))
    cls = np.asarray(cls, np.uint8)
    mins = np.array([x.min(), y.min(), z.min()])
    maxs = np.array([x.max(), y.max(), z.max()])
    center = (mins + maxs) / 2
    half = float((maxs - mins).max() / 2 * 1.0001 + 1e-6)
    keys = _assign_nodes(x, y, z, center, half, max_level, np.random.default_rng(seed))
    order = np.lexsort(keys.T[::-1])
    keys, x, y, z, cls = keys[order], x[order], y[order], z[order], cls[order]
    rec = _pack_points(x, y, z, cls, scales, offsets)
    # quantised coordinates define the header box
    qx, qy, qz = (rec[c] * scales[i] + offsets[i] for i, c in enumerate("XYZ"))
    bounds = (qx.max(), qx.min(), qy.max(), qy.min(), qz.max(), qz.min())
    uniq, starts = np.unique(keys, axis=0, return_index=True)
    ends = np.append(starts[1:], x.size)

    laz = lazrs.LazVlr.new_for_compression(_PF, 0, True)
    copc_len = 160
    vlrs_size = (_VLR_HEADER + copc_len) + (_VLR_HEADER + len(laz.record_data())) + \
        (_VLR_HEADER + len(wkt.encode()) + 1)
    data_start = _HEADER_SIZE + vlrs_size

    with open(path, "w+b") as f:
        f.write(b"\0" * data_start)
        comp = lazrs.LasZipCompressor(f, laz)
        comp.reserve_offset_to_chunk_table()
        for i, (a, b) in enumerate(zip(starts, ends)):
            comp.compress_many(rec[a:b].tobytes())
            if i + 1 < len(starts):  # done() closes the last one
                comp.finish_current_chunk()
        comp.done()
        f.flush()
        f.seek(data_start)
        table = lazrs.read_chunk_table(f, laz)
        nbytes = np.array([t[1] for t in table], np.int64)
        node_at = data_start + 8 + np.concatenate(([0], np.cumsum(nbytes)[:-1]))
        f.seek(0, 2)
        evlr_at = f.tell()
        entries = b"".join(struct.pack("<iiiiQii", *map(int, k), int(o), int(s), int(b - a))
                           for k, o, s, a, b in zip(uniq, node_at, nbytes, starts, ends))
        f.write(struct.pack("<H16sHQ32s", 0, b"copc", 1000, len(entries), b"EPT hierarchy"))
        f.write(entries)
        info = struct.pack("<3dddQQdd", *center, half, half / 64, evlr_at + _EVLR_HEADER,
                           len(entries), 0.0, float(x.size - 1)) + b"\0" * 88
        assert len(info) == copc_len
        vlrs = (_vlr("copc", 1, info, b"COPC info")
                + _vlr("laszip encoded", 22204, bytes(laz.record_data()), b"lazrs")
                + _vlr("LASF_Projection", 2112, wkt.encode() + b"\0", b"WKT"))
        assert len(vlrs) == vlrs_size
        n = x.size
        header = struct.pack(
            "<4sHH16sBB32s32sHHHIIBHI5I3d3d6dQQIQ15Q",
            b"LASF", 0, 0x10 | 0x1, b"\0" * 16, 1, 4, b"gisvis tests".ljust(32, b"\0"),
            b"copc_writer".ljust(32, b"\0"), 1, 2024, _HEADER_SIZE, data_start, 3,
            _PF | 0x80, _RECORD, 0, 0, 0, 0, 0, 0, *scales, *offsets, *bounds, 0, evlr_at, 1,
            n, n, *([0] * 14))
        assert len(header) == _HEADER_SIZE
        f.seek(0)
        f.write(header + vlrs)
    return {tuple(int(v) for v in k): (int(o), int(s), int(b - a))
            for k, o, s, a, b in zip(uniq, node_at, nbytes, starts, ends)}
