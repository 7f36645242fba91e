"""LAS/LAZ files that claim what they are not (gisvis.pointcloud._laz), issue #21 defects 1, 7, 8.

Every mutant is built at test time from the real AHN3 tile (``../shared/data``) in
``tmp_path``.  The truth is the LAS 1.2/1.4 header layout of the ASPRS specification (scale
factors at byte 131, offsets at 155, legacy point count at 107, 64-bit count at 247), not
gisvis's reader.  Cases that used to abort the process run in a subprocess, so an abort
fails the test instead of killing pytest.
"""

import logging
import struct
import subprocess
import sys

import laspy
import numpy as np
import pytest

from gisvis.errors import InputFormatError
from gisvis.pointcloud import _laz, iter_point_chunks, read_points

RD = "EPSG:28992"
SCALE_AT, OFFSET_AT = 131, 155  # LAS 1.x public header: x, y, z scale then offset (doubles)
LEGACY_COUNT_AT, COUNT64_AT = 107, 247


def _mutant(tmp_path, src, name, edit):
    data = bytearray(src.read_bytes())
    out = tmp_path / name
    out.write_bytes(bytes(edit(data)))
    return out


def _cli(*args, timeout=120):
    """``gisvis ...`` in a fresh interpreter: an abort (exit 134) shows as a return code."""
    code = "import sys; from gisvis.cli.main import cli; sys.exit(cli())"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=timeout)


def test_duplicated_block_is_an_error_not_an_abort(delft_laz, tmp_path):
    # issue #21 defect 1: 1,524 bytes duplicated at byte 9,150 made lazrs allocate ~32 GB
    bad = _mutant(tmp_path, delft_laz, "dup.laz",
                  lambda d: d[:9150] + d[9150:9150 + 1524] + d[9150:])
    out = tmp_path / "dsm.tif"
    r = _cli("dem", "build", str(bad), "-o", str(out), "--crs", RD)
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "chunk table" in lines[0]
    assert "backtrace" not in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]


def test_duplicated_block_in_process(delft_laz, tmp_path):
    bad = _mutant(tmp_path, delft_laz, "dup.laz",
                  lambda d: d[:9150] + d[9150:9150 + 1524] + d[9150:])
    code = (f"from gisvis.pointcloud import read_points\n"
            f"from gisvis.errors import InputFormatError\n"
            f"try:\n    read_points({str(bad)!r}, crs={RD!r})\n"
            f"except InputFormatError as e:\n    print('ok', e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("ok "), (r.returncode, r.stderr[-2000:])


@pytest.mark.parametrize("at,value", [
    (SCALE_AT, float("nan")), (SCALE_AT + 8, float("inf")), (SCALE_AT + 16, 0.0),
    (SCALE_AT, 1e300), (OFFSET_AT, float("inf")), (OFFSET_AT + 16, float("nan")),
    (OFFSET_AT + 8, -1e309)])
def test_nonfinite_scale_or_offset(delft_laz, tmp_path, at, value):
    # defect 7: NaN/inf scale or offset gave all-inf or NaN coordinates
    hdr = laspy.LasHeader.read_from(open(delft_laz, "rb"))
    k = (at - SCALE_AT) // 8
    before = np.concatenate((hdr.scales, hdr.offsets))[k]
    assert struct.unpack_from("<d", delft_laz.read_bytes(), at)[0] == before  # the layout
    bad = _mutant(tmp_path, delft_laz, "bad.laz",
                  lambda d: d[:at] + struct.pack("<d", value) + d[at + 8:])
    kind = "scale" if at < OFFSET_AT else "offsets"
    with pytest.raises(InputFormatError, match=kind):
        read_points(bad, crs=RD)
    with pytest.raises(InputFormatError, match=kind):
        iter_point_chunks(bad, crs=RD)


def test_truncated_laz_one_message_no_laspy_log(delft_laz, tmp_path):
    # defect 8: two 'ERROR laspy.lasreader' lines came before the gisvis message
    cut = _mutant(tmp_path, delft_laz, "cut.laz", lambda d: d[:len(d) // 2])
    out = tmp_path / "dsm.tif"
    r = _cli("dem", "build", str(cut), "-o", str(out), "--crs", RD)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "truncated" in lines[0], r.stderr
    assert "laspy" not in r.stderr and not out.exists()


def test_laspy_errors_are_debug_inside_the_reader(caplog):
    # what laspy logs while gisvis reads is demoted to DEBUG: silent at the default level
    lg = logging.getLogger("laspy.lasreader")
    with caplog.at_level(logging.WARNING):
        with _laz.quiet_laspy():
            lg.error("inside")
        lg.error("outside")
    assert [r.getMessage() for r in caplog.records] == ["outside"]


def _real_las(tmp_path, delft_laz, version, point_format, n=5000):
    src = laspy.read(str(delft_laz))
    hdr = laspy.LasHeader(version=version, point_format=point_format)
    hdr.scales, hdr.offsets = src.header.scales, src.header.offsets
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = src.x[:n], src.y[:n], src.z[:n]
    las.classification = src.classification[:n]
    path = tmp_path / f"real_{version}_{point_format}.las"
    las.write(str(path))
    return path, n


@pytest.mark.parametrize("version,point_format,count_at,fmt", [
    ("1.2", 1, LEGACY_COUNT_AT, "<I"), ("1.4", 6, COUNT64_AT, "<Q")])
@pytest.mark.parametrize("delta", [+10, -10])
def test_header_count_disagrees_with_data(delft_laz, tmp_path, version, point_format,
                                          count_at, fmt, delta):
    path, n = _real_las(tmp_path, delft_laz, version, point_format)
    assert struct.unpack_from(fmt, path.read_bytes(), count_at)[0] == n
    w = struct.calcsize(fmt)
    bad = _mutant(tmp_path, path, "count.las",
                  lambda d: d[:count_at] + struct.pack(fmt, n + delta) + d[count_at + w:])
    with pytest.raises(InputFormatError, match="truncated" if delta > 0 else "disagrees"):
        read_points(bad, crs=RD)


def test_laz_header_count_disagrees_with_chunk_table(delft_laz, tmp_path):
    # 4 chunks of 50,000 points cannot hold the 208,432 points the header says, nor 5 hold 1e9
    for n in (150_000, 1_000_000_000):
        at = LEGACY_COUNT_AT
        bad = _mutant(tmp_path, delft_laz, "count.laz",
                      lambda d: d[:at] + struct.pack("<I", n) + d[at + 4:])
        with pytest.raises(InputFormatError, match="chunk table"):
            read_points(bad, crs=RD)


def test_memory_budget(delft_laz, monkeypatch):
    monkeypatch.setattr(_laz, "memory_budget_bytes", lambda: 1_000_000)
    with pytest.raises(InputFormatError, match="budget.*bounds"):
        read_points(delft_laz, crs=RD)
    # streaming and windows hold less, so they are not refused
    assert sum(len(c) for c in iter_point_chunks(delft_laz, crs=RD)) == 208_432


def test_points_outside_header_box(delft_laz, tmp_path):
    # a header whose x max is 10 m short of the data: a stale header or corrupt data
    hdr = laspy.LasHeader.read_from(open(delft_laz, "rb"))
    max_x_at = 179  # max x, min x, max y, min y, max z, min z follow the offsets
    assert struct.unpack_from("<d", delft_laz.read_bytes(), max_x_at)[0] == hdr.maxs[0]
    bad = _mutant(tmp_path, delft_laz, "box.laz",
                  lambda d: d[:max_x_at] + struct.pack("<d", hdr.maxs[0] - 10) + d[max_x_at + 8:])
    with pytest.raises(InputFormatError, match="outside the header's range"):
        read_points(bad, crs=RD)


def test_real_file_passes_the_checks(delft_laz):
    hdr = _laz.read_header(delft_laz)
    _laz.check_layout(delft_laz, hdr, whole_read=True)
    assert len(read_points(delft_laz, crs=RD)) == hdr.point_count == 208_432


@pytest.mark.parametrize("at", [310, 312])
def test_zero_laszip_item_size_is_an_error_not_a_panic(delft_laz, tmp_path, at):
    # zeroed bytes inside the LASzip VLR's item list made lazrs panic (divide by zero):
    # pyo3's PanicException is a BaseException, so it escaped every `except Exception`
    hdr = laspy.LasHeader.read_from(open(delft_laz, "rb"))
    assert hdr.vlrs[0].record_id == 22204  # the LASzip VLR holds byte `at`
    bad = _mutant(tmp_path, delft_laz, "vlr.laz", lambda d: d[:at] + b"\0" * 4 + d[at + 4:])
    with pytest.raises(InputFormatError, match="LASzip VLR"):
        read_points(bad, crs=RD)
