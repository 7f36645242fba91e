"""Seeded mutation fuzzing of every public gisvis reader (issue 21).

Used by ``tests/fuzz/test_fuzz_readers.py`` (a short run in the normal test command, a long one
under ``pytest -m fuzz``) and by ``benchmarks/fuzz_readers.py`` (the issue's table).

Design
------
* **Seeds** are real files from ``../shared/data`` (LiDAR, GnssLogger, RINEX obs/nav,
  SP3, CLK, the Goteborg DSM) and files the product itself writes from them (sky masks in a
  GeoPackage and a GeoParquet computed on the real DSM, an XYZ cloud from the real LAZ),
  plus the bundled sample station table.  Nothing is copied into the repository.
* **Mutants** are a pure function of (target, index, seed): ``mutant(target, i)`` rebuilds
  any failing case exactly.  Kinds: truncation, byte flips, a numeric field replaced by
  NaN / inf / 1e309 / text / nothing (width-preserving or not), deleted header lines, CRLF
  line ends, a UTF-8 BOM, an empty file, random binary, a duplicated byte range; for the
  binary formats also a value written through the format's own structure (a LAS header
  scale, a GeoPackage cell, a Parquet list element, a GeoTIFF cell or geotransform).
* **The oracle**: a mutant either parses into finite, in-range values (each target has a
  validator naming what it checks) or raises a :class:`gisvis.errors.GisvisError`
  subclass.  Anything else -- another exception, a timeout, the worker process dying -- is
  "other"; values that fail the validator are "accepted nonsense".
* **Bounded time and memory**: mutants run in a worker subprocess under ``RLIMIT_AS``
  (3 GiB) with a per-mutant alarm; a worker that aborts (lazrs' 32 GB allocation did) is
  recorded against the mutant it was reading and restarted after it, so pytest survives.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "data"

MEMORY_LIMIT_BYTES = 3 << 30
MUTANT_TIMEOUT_S = 30
OUTCOMES = ("parsed", "gisvis error", "other exception", "accepted nonsense")

# Replacement values for a numeric field: what a corrupt or hand-edited file holds.
BAD_NUMBERS = ["NaN", "nan", "inf", "-inf", "Infinity", "1e309", "-1e309", "1e300", "-1e300",
               "99999999999999999999999", "abc", "1.2.3", "", " ", "0", "-0", "1e-320"]
_NUM_RE = re.compile(rb"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[EeDd][-+]?\d+)?")


# --------------------------------------------------------------------------- targets

@dataclass
class Target:
    """One public reader and its seeds."""

    name: str  # row label in the table
    reader: str  # key of READERS
    seeds: list  # file names in the seed folder
    binary: bool = False
    semantic: str | None = None  # structured value mutation for binary formats
    sidecars: tuple = ()  # files copied beside each mutant (same stem)


def _data(*parts):
    return SHARED.joinpath(*parts)


# name -> (path of the real file or None when made by make_seeds, made-by-product flag)
_REAL_SEEDS = {
    "ahn3_cropped_2.laz": _data("lidar", "ahn3_cropped_2.laz"),
    "pixel6.txt": _data("gnss", "android", "measurements", "pixel6.txt"),
    "gsdc23_gnss_log.txt": _data("gnss", "google_decimeter_2023", "2023-09-07-18-59-us-ca",
                                 "pixel7pro", "gnss_log.txt"),
    "pixel6.23o": _data("gnss", "android", "rinex_obs", "pixel6.23o"),
    "rinex_obs_mixed_types.20o": _data("gnss", "rinex", "obs", "rinex_obs_mixed_types.20o"),
    "z_tracking.rnx": _data("gnss", "rinex", "obs", "z_tracking.rnx"),
    "BRDC00WRD_S_20230730000_01D_MN.rnx": _data("gnss", "rinex", "nav",
                                                "BRDC00WRD_S_20230730000_01D_MN.rnx"),
    "BRDM00DLR_S_20230730000_01D_MN.rnx": _data("gnss", "rinex", "nav",
                                                "BRDM00DLR_S_20230730000_01D_MN.rnx"),
    "brdc1370.20n": _data("gnss", "rinex", "nav", "brdc1370.20n"),
    "brdc1370.20g": _data("gnss", "rinex", "nav", "brdc1370.20g"),
    "COD0OPSRAP_20230730000_01D_05M_ORB.SP3": _data("gnss", "sp3",
                                                    "COD0OPSRAP_20230730000_01D_05M_ORB.SP3"),
    "com19402.sp3": _data("gnss", "sp3", "com19402.sp3"),
    "COD0OPSRAP_20230730000_01D_30S_CLK.CLK": _data("gnss", "clk",
                                                    "COD0OPSRAP_20230730000_01D_30S_CLK.CLK"),
    "com19402.clk": _data("gnss", "clk", "com19402.clk"),
    "goteborg_DSM.tif": _data("dsm", "goteborg_DSM.tif"),
    "goteborg_DEM.tif": _data("dsm", "goteborg_DEM.tif"),
    "stations.csv": ROOT / "sample_dem" / "stations.csv",
}

TARGETS = [
    Target("read_points (LAZ)", "points", ["ahn3_cropped_2.laz"], binary=True, semantic="las_header"),
    Target("read_points (XYZ)", "points", ["ahn3_cropped_2.xyz"]),
    Target("read_android", "android", ["pixel6.txt", "gsdc23_gnss_log.txt"]),
    Target("read_rinex_obs", "rinex_obs", ["pixel6.23o", "rinex_obs_mixed_types.20o", "z_tracking.rnx"]),
    Target("read_nav", "nav", ["BRDC00WRD_S_20230730000_01D_MN.rnx", "BRDM00DLR_S_20230730000_01D_MN.rnx",
                               "brdc1370.20n", "brdc1370.20g"]),
    Target("read_sp3", "sp3", ["COD0OPSRAP_20230730000_01D_05M_ORB.SP3", "com19402.sp3"]),
    Target("read_clk", "clk", ["COD0OPSRAP_20230730000_01D_30S_CLK.CLK", "com19402.clk"]),
    Target("read_skymask (GPKG)", "skymask_gpkg", ["goteborg_masks.gpkg"], binary=True, semantic="gpkg"),
    Target("read_skymasks (GeoParquet)", "skymask_parquet", ["goteborg_masks.parquet"], binary=True,
           semantic="parquet"),
    Target("read_raster / read_dsm", "raster", ["goteborg_DSM.tif", "goteborg_DEM.tif"], binary=True,
           semantic="tiff"),
    Target("read_stations", "stations", ["stations.csv"], sidecars=(".prj",)),
]
TARGETS_BY_NAME = {t.name: t for t in TARGETS}

# Three observers inside the Goteborg DSM (EPSG:3007, x 147720-147954, y 6398557-6398780).
MASK_STATIONS = {"s1": (147800.5, 6398650.5), "s2": (147850.5, 6398700.5),
                 "s3": (147900.5, 6398620.5)}


def make_seeds(seed_dir) -> Path:
    """Put every seed into ``seed_dir`` (real files copied, product files written).

    Raises
    ------
    FileNotFoundError
        ``../shared/data`` (or one of its files) is missing: the caller skips.
    """
    seed_dir = Path(seed_dir)
    seed_dir.mkdir(parents=True, exist_ok=True)
    for name, src in _REAL_SEEDS.items():
        if not src.is_file():
            raise FileNotFoundError(src)
        if not (seed_dir / name).exists():
            shutil.copyfile(src, seed_dir / name)
    shutil.copyfile(ROOT / "sample_dem" / "stations.prj", seed_dir / "stations.prj")
    xyz = seed_dir / "ahn3_cropped_2.xyz"
    if not xyz.exists():
        from gisvis.pointcloud import read_points

        pc = read_points(seed_dir / "ahn3_cropped_2.laz", crs="EPSG:28992")
        k = np.arange(0, len(pc.x), 97)[:2000]  # a spread-out 2,000-point subset
        rows = np.column_stack([pc.x[k], pc.y[k], pc.z[k], pc.classification[k]])
        with open(xyz, "w") as f:
            f.write("x y z classification\n")
            np.savetxt(f, rows, fmt=["%.3f", "%.3f", "%.3f", "%d"])
    gpkg, parquet = seed_dir / "goteborg_masks.gpkg", seed_dir / "goteborg_masks.parquet"
    if not (gpkg.exists() and parquet.exists()):
        from gisvis.horizon import compute_horizons
        from gisvis.skymask import write_skymasks_gpkg, write_skymasks_parquet

        dsm = seed_dir / "goteborg_DSM.tif"
        xs, ys = zip(*MASK_STATIONS.values())
        masks = compute_horizons(dsm, np.array(xs), np.array(ys), step_deg=5.0,
                                 max_distance_m=150.0, station_ids=list(MASK_STATIONS))
        write_skymasks_gpkg(masks, gpkg, overwrite=True)
        write_skymasks_parquet(masks, parquet, overwrite=True)
    return seed_dir


# --------------------------------------------------------------------------- mutations

TEXT_KINDS = ["truncate", "byte_flip", "numeric", "numeric", "numeric", "delete_header",
              "delete_line", "crlf", "bom", "empty", "binary", "dup_range"]
BINARY_KINDS = ["truncate", "byte_flip", "byte_flip", "dup_range", "empty", "binary", "bom",
                "semantic", "semantic", "semantic"]


def _header_end(lines) -> int:
    for k, ln in enumerate(lines[:500]):
        if b"END OF HEADER" in ln:
            return k + 1
    k = 0
    while k < len(lines) and lines[k][:1] in (b"#", b"+", b"%", b"/"):
        k += 1
    return max(k, 1)


def mutate_bytes(data: bytes, kind: str, rng) -> tuple[bytes, str]:
    """A byte-level mutant of ``data`` and a description of what was done."""
    n = len(data)
    if kind == "truncate":
        k = int(rng.integers(0, max(n, 1)))
        return data[:k], f"truncated at byte {k} of {n}"
    if kind == "byte_flip":
        b = bytearray(data)
        m = int(rng.integers(1, 9))
        where = sorted(int(v) for v in rng.integers(0, max(n, 1), m))
        for k in where:
            if k < len(b):
                b[k] = int(rng.integers(0, 256))
        return bytes(b), f"{m} bytes set at {where[:8]}"
    if kind == "dup_range":
        a = int(rng.integers(0, max(n, 1)))
        ln = int(rng.integers(1, max(2, min(4096, n - a + 1))))
        return data[:a + ln] + data[a:a + ln] + data[a + ln:], f"bytes {a}..{a + ln} duplicated"
    if kind == "empty":
        return b"", "empty file"
    if kind == "binary":
        m = int(rng.integers(1, 4096))
        return rng.integers(0, 256, m, dtype=np.uint8).tobytes(), f"{m} random bytes"
    if kind == "bom":
        return b"\xef\xbb\xbf" + data, "UTF-8 BOM prepended"
    if kind == "crlf":
        return data.replace(b"\r\n", b"\n").replace(b"\n", b"\r\n"), "CRLF line ends"
    lines = data.split(b"\n")
    if kind == "delete_line":
        k = int(rng.integers(0, len(lines)))
        return b"\n".join(lines[:k] + lines[k + 1:]), f"line {k + 1} deleted"
    if kind == "delete_header":
        h = _header_end(lines)
        if rng.random() < 0.3:
            return b"\n".join(lines[h:]), f"header (lines 1-{h}) deleted"
        k = int(rng.integers(0, h))
        return b"\n".join(lines[:k] + lines[k + 1:]), f"header line {k + 1} deleted"
    if kind == "numeric":
        for _ in range(20):
            k = int(rng.integers(0, len(lines)))
            toks = list(_NUM_RE.finditer(lines[k]))
            if toks:
                break
        else:
            return data[: n // 2], f"no number found; truncated at {n // 2}"
        t = toks[int(rng.integers(0, len(toks)))]
        new = BAD_NUMBERS[int(rng.integers(0, len(BAD_NUMBERS)))].encode()
        old = t.group()
        keep_width = rng.random() < 0.6 and len(new) <= len(old)
        rep = new.rjust(len(old)) if keep_width else new
        ln = lines[k][: t.start()] + rep + lines[k][t.end():]
        return (b"\n".join(lines[:k] + [ln] + lines[k + 1:]),
                f"line {k + 1}: {old.decode()!r} -> {rep.decode()!r}")
    raise ValueError(kind)


def _semantic_las(path: Path, rng) -> str:
    import struct

    # LAS 1.2 public header: scale x/y/z at 131, offset at 155, max/min x/y/z from 179,
    # point count at 107, offset to point data at 96.
    fields = [("x scale", 131, "d"), ("y scale", 139, "d"), ("z scale", 147, "d"),
              ("x offset", 155, "d"), ("y offset", 163, "d"), ("z offset", 171, "d"),
              ("max x", 179, "d"), ("min x", 187, "d"), ("max z", 211, "d"),
              ("point count", 107, "I"), ("offset to points", 96, "I"), ("header size", 94, "H")]
    name, off, fmt = fields[int(rng.integers(0, len(fields)))]
    if fmt == "d":
        v = [math.nan, math.inf, -math.inf, 0.0, 1e300, -1e-300][int(rng.integers(0, 6))]
    else:
        v = [0, 1, 2**(8 * struct.calcsize(fmt)) - 1, 12345][int(rng.integers(0, 4))]
    with open(path, "r+b") as f:
        f.seek(off)
        f.write(struct.pack("<" + fmt, v))
    return f"LAS header {name} = {v!r}"


def _semantic_gpkg(path: Path, rng) -> str:
    con = sqlite3.connect(path)
    try:
        # The R-tree triggers call SpatiaLite functions plain sqlite lacks; attribute
        # edits leave the spatial index right without them.
        for (name,) in con.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'").fetchall():
            con.execute(f'DROP TRIGGER "{name}"')
        table, cols = [("barrier_points", ["el_deg", "dist_m", "az_deg", "x_m", "y_m", "z_m", "edge"]),
                       ("station", ["obs_x_m", "obs_y_m", "obs_z_m", "params_json", "station_id"])][
            int(rng.random() < 0.3)]
        have = {r[1] for r in con.execute(f"PRAGMA table_info('{table}')")}
        cols = [c for c in cols if c in have] or sorted(have)
        col = cols[int(rng.integers(0, len(cols)))]
        n = con.execute(f"SELECT count(*) FROM '{table}'").fetchone()[0]
        choice = int(rng.integers(0, 8))
        if choice == 7 and n:
            con.execute(f"DELETE FROM '{table}' WHERE rowid IN (SELECT rowid FROM '{table}' "
                        f"ORDER BY random() LIMIT {int(rng.integers(1, n + 1))})")
            desc = f"rows of {table} deleted"
        else:
            v = [math.inf, -math.inf, 1e300, -5.0, None, "abc", 1e309, 400.0][choice]
            rid = int(rng.integers(1, max(n, 1) + 1))
            con.execute(f"UPDATE '{table}' SET \"{col}\" = ? WHERE rowid = ?", (v, rid))
            desc = f"{table}.{col} row {rid} = {v!r}"
        con.commit()
    except sqlite3.DatabaseError as exc:
        desc = f"sqlite refused ({exc})"
    finally:
        con.close()
    return desc


def _semantic_parquet(path: Path, rng) -> str:
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    meta = t.schema.metadata
    names = [n for n in t.column_names if n != "geometry"]
    col = names[int(rng.integers(0, len(names)))]
    arr = t.column(col).to_pylist()
    r = int(rng.integers(0, len(arr)))
    v = [math.nan, math.inf, -math.inf, 1e300, -7.0, None, 400.0][int(rng.integers(0, 7))]
    if isinstance(arr[r], list) and arr[r]:
        k = int(rng.integers(0, len(arr[r])))
        if rng.random() < 0.2:
            arr[r] = arr[r][: k]
            desc = f"{col}[{r}] cut to {k} values"
        else:
            arr[r][k] = bool(v) if isinstance(arr[r][k], bool) else v
            desc = f"{col}[{r}][{k}] = {v!r}"
    elif isinstance(arr[r], str):
        arr[r] = ["", "{", "x" * 5, "null"][int(rng.integers(0, 4))]
        desc = f"{col}[{r}] = {arr[r]!r}"
    else:
        arr[r] = v
        desc = f"{col}[{r}] = {v!r}"
    try:
        new = pa.array(arr, type=t.schema.field(col).type)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError):
        new = pa.array(arr)
    t = t.set_column(t.column_names.index(col), col, new).replace_schema_metadata(meta)
    pq.write_table(t, path)
    return desc


def _semantic_tiff(path: Path, rng) -> str:
    import rasterio
    from affine import Affine

    choice = int(rng.integers(0, 3))  # (rasterio cannot remove a CRS in place)
    with rasterio.open(path, "r+") as ds:
        if choice == 0:
            a = ds.read(1)
            r, c = int(rng.integers(0, a.shape[0])), int(rng.integers(0, a.shape[1]))
            v = [np.inf, -np.inf, np.nan][int(rng.integers(0, 3))]
            a[r, c] = v
            ds.write(a, 1)
            return f"cell ({r}, {c}) = {v}"
        if choice == 1:
            t = ds.transform
            vals = [t.a, t.b, t.c, t.d, t.e, t.f]
            k = int(rng.integers(0, 6))
            vals[k] = [math.nan, math.inf, 0.0, -vals[k]][int(rng.integers(0, 4))]
            ds.transform = Affine(*vals)
            return f"geotransform[{k}] = {vals[k]!r}"
        v = [np.nan, 1e38, -1e38, 0.0][int(rng.integers(0, 4))]
        ds.nodata = v
        return f"nodata = {v}"


_SEMANTIC = {"las_header": _semantic_las, "gpkg": _semantic_gpkg, "parquet": _semantic_parquet,
             "tiff": _semantic_tiff}


def mutant(target: Target, i: int, seed_dir, out_dir, base_seed: int = 21) -> tuple[Path, str]:
    """Write mutant ``i`` of ``target`` into ``out_dir``: (its path, a description)."""
    rng = np.random.default_rng([base_seed, i, sum(target.name.encode())])
    seed = target.seeds[i % len(target.seeds)]
    src = Path(seed_dir) / seed
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dst = out_dir / f"m{i}_{seed}"
    for ext in target.sidecars:
        shutil.copyfile(src.with_suffix(ext), dst.with_suffix(ext))
    kinds = BINARY_KINDS if target.binary else TEXT_KINDS
    kind = kinds[int(rng.integers(0, len(kinds)))]
    if kind == "semantic" and target.semantic:
        shutil.copyfile(src, dst)
        try:
            desc = _SEMANTIC[target.semantic](dst, rng)
        except Exception as exc:  # noqa: BLE001 - the format library refused the edit: fall back
            data, desc = mutate_bytes(src.read_bytes(), "byte_flip", rng)
            dst.write_bytes(data)
            return dst, f"{seed}: byte_flip: {desc} (structured edit refused: {type(exc).__name__})"
        return dst, f"{seed}: semantic: {desc}"
    data, desc = mutate_bytes(src.read_bytes(), kind, rng)
    dst.write_bytes(data)
    return dst, f"{seed}: {kind}: {desc}"


# --------------------------------------------------------------------------- readers + oracles

_SV_RE = re.compile(r"^[GRECJSI]\d{1,3}$")


def _bad(cond_bad, what):
    return [what] if bool(np.any(cond_bad)) else []


def _finite_or_nan(v):
    v = np.asarray(v, dtype=np.float64)
    return ~np.isinf(v)


def _check_points(pc):
    out = []
    for k in ("x", "y", "z"):
        v = getattr(pc, k)
        out += _bad(~np.isfinite(v), f"{k} not finite")
        out += _bad(np.abs(v) > 1e9, f"|{k}| > 1e9")
    out += _bad(len(pc.x) == 0, "no points but no error")
    return out


def _check_android(log):
    r = log.raw
    out = []
    pr = r["pseudorange_m"].to_numpy(np.float64)
    out += _bad(~np.isfinite(pr) | (pr < 1e7) | (pr > 4.5e7), "pseudorange_m outside (1e7, 4.5e7) m")
    cn0 = r["cn0_dbhz"].to_numpy(np.float64)
    out += _bad(~np.isfinite(cn0) | (cn0 < 0) | (cn0 > 100), "cn0_dbhz not in [0, 100]")
    out += _bad(~_finite_or_nan(r["prr_mps"]), "prr_mps infinite")
    t = r["gps_time_ns"].to_numpy()
    out += _bad((t <= 0) | (t > 7e18), "gps_time_ns outside 1980-2200")
    f = r["carrier_hz"].to_numpy(np.float64)
    out += _bad(~np.isfinite(f) | (f < 1e8) | (f > 3e9), "carrier_hz outside 0.1-3 GHz")
    out += _bad([not _SV_RE.match(str(s)) for s in r["sv"]], "bad sv name")
    return out


def _check_rinex_obs(df):
    out = []
    for col, lo, hi in (("pseudorange_m", 0, 1e9), ("cn0_dbhz", 0, 100), ("prr_mps", -1e6, 1e6),
                        ("adr_m", -1e12, 1e12)):
        v = df[col].to_numpy(np.float64)
        out += _bad(~np.isnan(v) & ~((v >= lo) & (v <= hi)), f"{col} outside [{lo:g}, {hi:g}]")
    t = df["gps_time_ns"].to_numpy()
    out += _bad((t <= 0) | (t > 7e18), "gps_time_ns outside 1980-2200")
    out += _bad(~np.isfinite(df["carrier_hz"].to_numpy(np.float64)) & (df["signal"] != "G1")
                & (df["signal"] != "G2"), "carrier_hz not finite")
    out += _bad([not _SV_RE.match(str(s)) for s in df["sv"]], "bad sv name")
    return out


def _check_nav(nav):
    r = nav.records
    out = []
    for c in ("toe_gps_s", "toc_gps_s", "group_delay_s"):
        v = r[c].to_numpy(np.float64)
        out += _bad(~np.isfinite(v), f"{c} not finite")
    t = r["toe_gps_s"].to_numpy(np.float64)
    out += _bad((t < 0) | (t > 7e9), "toe outside 1980-2200")
    out += _bad(np.abs(r["group_delay_s"].to_numpy(np.float64)) > 1e-5, "|group delay| > 10 us")
    kep = r[r["constellation"] != "R"]
    if len(kep):
        for c in ("af0_s", "af1_sps", "m0_rad", "e", "sqrt_a_sqrtm", "omega0_rad", "i0_rad",
                  "omega_rad", "omega_dot_radps", "idot_radps", "delta_n_radps", "crs_m", "crc_m",
                  "cuc_rad", "cus_rad", "cic_rad", "cis_rad"):
            out += _bad(~np.isfinite(kep[c].to_numpy(np.float64)), f"{c} not finite")
        e = kep["e"].to_numpy(np.float64)
        out += _bad((e < 0) | (e >= 1), "eccentricity outside [0, 1)")
        a = kep["sqrt_a_sqrtm"].to_numpy(np.float64)
        out += _bad((a < 1e3) | (a > 1e4), "sqrt(a) outside [1e3, 1e4]")
    glo = r[r["constellation"] == "R"]
    if len(glo):
        for c in ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "clock_bias_s"):
            v = glo[c].to_numpy(np.float64)
            out += _bad(~np.isfinite(v), f"GLONASS {c} not finite")
        xyz = glo[["x_m", "y_m", "z_m"]].to_numpy(np.float64)
        out += _bad(np.abs(xyz) > 1e8, "GLONASS position beyond 1e8 m")
    return out


def _check_sp3(sp3):
    out = []
    e = np.asarray(sp3.epochs_gps_s, np.float64)
    out += _bad(~np.isfinite(e) | (e < 0) | (e > 7e9), "epoch not finite / outside 1980-2200")
    out += _bad(np.isinf(sp3.pos_m) | (np.abs(np.nan_to_num(sp3.pos_m)) > 1e8), "position inf or > 1e8 m")
    out += _bad(np.isinf(sp3.clock_s) | (np.abs(np.nan_to_num(sp3.clock_s)) > 1), "clock inf or > 1 s")
    out += _bad([not _SV_RE.match(str(s)) for s in sp3.svs], "bad sv name")
    return out


def _check_clk(clk):
    r = clk.records
    t, c = r["gps_time_s"].to_numpy(np.float64), r["clock_s"].to_numpy(np.float64)
    return (_bad(~np.isfinite(t) | (t < 0) | (t > 7e9), "time not finite / outside 1980-2200")
            + _bad(~np.isfinite(c) | (np.abs(c) > 1), "clock not finite or > 1 s")
            + _bad([not _SV_RE.match(str(s)) for s in r["sv"]], "bad sv name"))


def _check_masks(masks):
    out = []
    if not masks:
        out.append("no masks but no error")
    for m in masks:
        az = m.az_deg
        out += _bad(~np.isfinite(az) | (az < 0) | (az >= 360), "az outside [0, 360)")
        out += _bad(np.diff(az) <= 0, "az not increasing")
        out += _bad(~np.isnan(m.el_deg) & ~(np.abs(m.el_deg) <= 90), "el outside [-90, 90]")
        out += _bad(~np.isnan(m.dist_m) & ~((m.dist_m >= 0) & np.isfinite(m.dist_m)),
                    "dist negative or infinite")
        for k in ("x_m", "y_m", "z_m"):
            out += _bad(np.isinf(getattr(m, k)), f"{k} infinite")
        out += _bad(~np.isfinite(m.observer), "observer not finite")
    return out


def _check_raster(res):
    a, g = res
    out = _bad(np.isinf(a), "inf cell")
    out += _bad(a.ndim != 2 or a.size == 0, "empty or not 2-D")
    out += _bad(not (math.isfinite(g.res) and g.res > 0), "cell size not finite positive")
    out += _bad(not (math.isfinite(g.x0) and math.isfinite(g.y_top)), "origin not finite")
    return out


def _check_stations(gdf):
    out = []
    for c in ("x_m", "y_m", "z_m", "height_m"):
        if c in gdf:
            v = gdf[c].to_numpy(np.float64)
            out += _bad(~np.isfinite(v) if c in ("x_m", "y_m") else np.isinf(v), f"{c} not finite")
    ids = gdf["station_id"].astype(str)
    out += _bad(ids.duplicated().any() or (ids.str.len() == 0).any(), "duplicate or empty station id")
    out += _bad(len(gdf) == 0, "no stations but no error")
    return out


def _read_points(p, mode):
    from gisvis.pointcloud import read_points
    return read_points(p, crs="EPSG:28992")


def _read_android(p, mode):
    from gisvis.gnss.readers import read_android
    return read_android(p, on_bad_lines=mode)


def _bad_lines_kw(mode):
    # FUZZ_ON_BAD_LINES=0: a baseline tree whose RINEX/SP3/CLK readers predate on_bad_lines.
    return {"on_bad_lines": mode} if os.environ.get("FUZZ_ON_BAD_LINES", "1") == "1" else {}


def _read_rinex_obs(p, mode):
    from gisvis.gnss.readers import read_rinex_obs
    return read_rinex_obs(p, **_bad_lines_kw(mode))


def _read_nav(p, mode):
    from gisvis.gnss.readers import read_nav
    return read_nav(p, **_bad_lines_kw(mode))


def _read_sp3(p, mode):
    from gisvis.gnss.readers import read_sp3
    return read_sp3(p, **_bad_lines_kw(mode))


def _read_clk(p, mode):
    from gisvis.gnss.readers import read_clk
    return read_clk(p, **_bad_lines_kw(mode))


def _read_mask_gpkg(p, mode):
    from gisvis.skymask import read_skymask, read_skymasks
    if mode == "skip":  # alternate the two public readers
        return [read_skymask(p, station_id="s2")]
    return read_skymasks(p)


def _read_mask_parquet(p, mode):
    from gisvis.errors import InputFormatError
    from gisvis.skymask import read_skymasks, read_skymasks_parquet
    try:
        return read_skymasks(p)
    except InputFormatError as exc:  # read_skymasks without GeoParquet support
        if "cannot read a sky mask from" not in str(exc):
            raise
    return read_skymasks_parquet(p)


def _read_raster(p, mode):
    from gisvis.io.raster import read_dsm, read_raster
    return read_dsm(p) if mode == "skip" else read_raster(p)


def _read_stations(p, mode):
    from gisvis.batch.horizons import read_stations
    return read_stations(p)


READERS = {
    "points": (_read_points, _check_points),
    "android": (_read_android, _check_android),
    "rinex_obs": (_read_rinex_obs, _check_rinex_obs),
    "nav": (_read_nav, _check_nav),
    "sp3": (_read_sp3, _check_sp3),
    "clk": (_read_clk, _check_clk),
    "skymask_gpkg": (_read_mask_gpkg, _check_masks),
    "skymask_parquet": (_read_mask_parquet, _check_masks),
    "raster": (_read_raster, _check_raster),
    "stations": (_read_stations, _check_stations),
}


def _read_abort(p, mode):
    os.abort()  # what lazrs' failed 32 GB allocation did to the whole process


READERS["abort"] = (_read_abort, lambda res: [])
# Not a reader: checks that a worker dying on a mutant is charged to it and resumed after.
PROBES = {"abort probe": Target("abort probe", "abort", ["pixel6.txt"])}


class _Timeout(BaseException):
    """Raised by the alarm; a BaseException so a reader's ``except Exception`` keeps it."""


def run_one(target: Target, i: int, seed_dir, out_dir) -> dict:
    """Make and read mutant ``i``; the outcome record (in this process)."""
    import warnings

    from gisvis.errors import GisvisError

    path, desc = mutant(target, i, seed_dir, out_dir)
    reader, check = READERS[target.reader]
    mode = "skip" if i % 2 and os.environ.get("FUZZ_ON_BAD_LINES", "1") == "1" else "error"
    rec = {"target": target.name, "i": i, "mutation": desc, "mode": mode}
    t0 = time.perf_counter()

    def alarm(signum, frame):
        raise _Timeout()

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(MUTANT_TIMEOUT_S)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = reader(path, mode)
        signal.alarm(0)
        problems = check(res)
        rec["outcome"] = "accepted nonsense" if problems else "parsed"
        if problems:
            rec["detail"] = "; ".join(sorted(set(problems)))
    except _Timeout:
        rec["outcome"], rec["detail"] = "other exception", f"timeout after {MUTANT_TIMEOUT_S} s"
    except GisvisError as exc:
        rec["outcome"], rec["detail"] = "gisvis error", f"{type(exc).__name__}: {str(exc)[:200]}"
    except BaseException as exc:  # noqa: BLE001 - the point is to catch everything
        rec["outcome"], rec["detail"] = "other exception", f"{type(exc).__name__}: {str(exc)[:300]}"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    rec["seconds"] = round(time.perf_counter() - t0, 4)
    for p in Path(out_dir).glob(f"m{i}_*"):
        if p.is_file():
            p.unlink()
    return rec


def _worker(args):
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))
    target = TARGETS_BY_NAME.get(args.target) or PROBES[args.target]
    with open(args.results, "a") as f:
        for i in range(args.start, args.stop):
            f.write(json.dumps({"i": i, "state": "start"}) + "\n")
            f.flush()
            rec = run_one(target, i, args.seed_dir, args.work_dir)
            f.write(json.dumps(rec) + "\n")
            f.flush()


@dataclass
class Result:
    """Outcomes of one target's mutants."""

    target: str
    records: list = field(default_factory=list)

    def counts(self) -> dict:
        c = dict.fromkeys(OUTCOMES, 0)
        for r in self.records:
            c[r["outcome"]] += 1
        return c

    def failures(self) -> list:
        return [r for r in self.records if r["outcome"] in ("other exception", "accepted nonsense")]


def run_target(target: Target, n: int, seed_dir, work_dir, *, start: int = 0,
               batch_timeout_s: float = 3600.0, baseline=None, error_only: bool = False) -> Result:
    """Run mutants ``start .. start + n - 1`` of ``target`` in worker subprocesses.

    A worker that dies (abort, memory limit, signal) is charged to the mutant it was
    reading ("other exception: process died") and a new worker resumes after it.
    ``baseline``: a folder holding an older ``gisvis`` package tree (e.g. from
    ``git archive``) that the workers import instead, for a before/after table; it implies
    ``error_only`` (every mutant read with the default ``on_bad_lines="error"``, where
    otherwise odd mutants use ``"skip"``).
    """
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    tag = re.sub(r"\W+", "_", target.name) + ("_baseline" if baseline else "") + (
        "_error" if error_only else "")
    results = work_dir / f"{tag}.jsonl"
    results.unlink(missing_ok=True)
    out = Result(target.name)
    i, stop = start, start + n
    env = dict(os.environ, PYTHONWARNINGS="ignore", NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    if baseline:
        env.update(PYTHONPATH=str(Path(baseline).resolve()))
    if baseline or error_only:
        env.update(FUZZ_ON_BAD_LINES="0")
    deadline = time.monotonic() + batch_timeout_s
    while i < stop:
        cmd = [sys.executable, str(Path(__file__).resolve()), "worker", "--target", target.name,
               "--start", str(i), "--stop", str(stop), "--seed-dir", str(seed_dir),
               "--work-dir", str(work_dir / tag), "--results", str(results)]
        try:
            proc = subprocess.run(cmd, env=env, capture_output=True, check=False,
                                  timeout=max(deadline - time.monotonic(), 1.0))
            rc, err = proc.returncode, proc.stderr.decode(errors="replace")
        except subprocess.TimeoutExpired:
            rc, err = -9, "batch timeout"
        done, started = {}, None
        for line in results.read_text().splitlines() if results.exists() else []:
            r = json.loads(line)
            if r.get("state") == "start":
                started = r["i"]
            else:
                done[r["i"]] = r
        out.records = [done[k] for k in sorted(done)]
        if rc == 0 and all(k in done for k in range(start, stop)):
            break
        crashed = started if started is not None and started not in done else i
        if crashed not in done:
            tail = err.strip().splitlines()[-1:] or [""]
            with open(results, "a") as f:
                f.write(json.dumps({"target": target.name, "i": crashed,
                                    "mutation": mutant_description(target, crashed, seed_dir),
                                    "outcome": "other exception",
                                    "detail": f"process died (exit {rc}): {tail[0][:200]}"}) + "\n")
        i = crashed + 1
        if time.monotonic() > deadline:
            break
    done = {}
    for line in results.read_text().splitlines():
        r = json.loads(line)
        if r.get("state") != "start":
            done[r["i"]] = r
    out.records = [done[k] for k in sorted(done)]
    return out


def mutant_description(target, i, seed_dir) -> str:
    """The description of mutant ``i`` (rebuilt in a scratch folder)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        return mutant(target, i, seed_dir, d)[1]


def table(results, baseline=None) -> str:
    """The issue's markdown table of a list of :class:`Result`; with ``baseline`` (the
    same targets run on an older tree) each cell reads ``ours (baseline)``."""
    head = "| reader | mutants | parsed | gisvis error | other exception | accepted nonsense |"
    rows = [head, "|---|---|---|---|---|---|"]
    for k, r in enumerate(results):
        c = r.counts()
        b = baseline[k].counts() if baseline else None
        cells = [f"{c[o]} ({b[o]})" if b else str(c[o]) for o in OUTCOMES]
        rows.append(f"| `{r.target}` | {len(r.records)} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["worker"])
    ap.add_argument("--target", required=True)
    ap.add_argument("--start", type=int, required=True)
    ap.add_argument("--stop", type=int, required=True)
    ap.add_argument("--seed-dir", required=True)
    ap.add_argument("--work-dir", required=True)
    ap.add_argument("--results", required=True)
    _worker(ap.parse_args())
