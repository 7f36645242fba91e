"""The bundled synthetic sample scene (layer 3, data): a 300 m x 300 m campus in EPSG:5186.

:func:`sample_paths` and :func:`sample_sessions` give the files of ``sample_dem/`` (point
cloud, DSM, DTM, stations, the simulated phone sessions); the scene's definition is the
rest of this module.  Making the files runs the engines, so it lives in a face above them,
:mod:`gisvis.make_sample`.

The scene is defined analytically (:func:`campus_surface`), so every product made
from it (point cloud, DSM, horizons) can be checked against exact truth.  It
mirrors the environments of the paper's Yeungnam University sites: an open sports
field, low-rise blocks with street trees, a high-rise street canyon and a
courtyard enclosed by tall buildings.

Coordinates are Korea 2000 / Central Belt 2010 (EPSG:5186), metres; heights are
metres.  Local scene coordinates ``u = x - CAMPUS_ORIGIN[0]``,
``v = y - CAMPUS_ORIGIN[1]`` run from 0 to 300.

The point cloud is simulated in independent 10 m tiles, each with its own seeded
generator, so a sub-area (``bbox``) regenerates exactly the points of the full
cloud that fall inside it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gisvis._validate import finite, in_range, positive
from gisvis.errors import InputFormatError, ParameterError

__all__ = [
    "CAMPUS_CRS",
    "CAMPUS_ORIGIN",
    "CAMPUS_SIZE_M",
    "CAMPUS_BOUNDS",
    "SEED",
    "DENSITY_PER_M2",
    "NOISE_M",
    "campus_ground",
    "campus_surface",
    "campus_buildings",
    "campus_trees",
    "campus_stations",
    "campus_point_cloud",
    "sample_paths",
    "sample_sessions",
    "SESSION_FILES",
    "SESSION_STATIONS",
]

CAMPUS_CRS = "EPSG:5186"
CAMPUS_ORIGIN = (358700.0, 177600.0)  # lower-left corner, near the paper's YU1 station
CAMPUS_SIZE_M = 300.0
CAMPUS_BOUNDS = (CAMPUS_ORIGIN[0], CAMPUS_ORIGIN[1],
                 CAMPUS_ORIGIN[0] + CAMPUS_SIZE_M, CAMPUS_ORIGIN[1] + CAMPUS_SIZE_M)

# Committed defaults of sample_dem/ (changing any of them changes the files).
SEED = 5186
DENSITY_PER_M2 = 3.0
NOISE_M = 0.015
GROUND_FRACTION_UNDER_CANOPY = 0.3
TILE_M = 10.0
LAS_SCALE_M = 0.001

CLASS_GROUND = 2
CLASS_HIGH_VEGETATION = 5
CLASS_BUILDING = 6

_SAMPLE_DIR = Path(__file__).resolve().parents[1] / "sample_dem"
FILE_NAMES = {
    "laz": "campus.laz",
    "dsm": "campus_dsm.tif",
    "dtm": "campus_dtm.tif",
    "stations": "stations.csv",
    "stations_prj": "stations.prj",
}

#: Files of each simulated session folder (``sample_dem/make_sessions.py`` writes them).
SESSION_FILES = {"log": "gnss_log.txt.gz", "nav": "nav.rnx.gz", "truth": "truth.csv",
                 "labels": "labels.csv.gz", "json": "session.json"}
#: Environment (session folder) -> its station of :func:`campus_stations`.
SESSION_STATIONS = {"open_field": "OF1", "low_rise": "LR1", "high_rise": "HR1", "tall_buildings": "TB1"}


# --------------------------------------------------------------------------- scene

def campus_ground(x, y) -> np.ndarray:
    """Bare-ground height (m) of the campus at map coordinates ``(x, y)``.

    A plane rising 1 cm/m to the east and 0.5 cm/m to the north from 60 m at
    the origin, plus a gentle +-0.4 m undulation.
    """
    u = np.asarray(x, dtype=np.float64) - CAMPUS_ORIGIN[0]
    v = np.asarray(y, dtype=np.float64) - CAMPUS_ORIGIN[1]
    return (60.0 + 0.01 * u + 0.005 * v
            + 0.4 * np.sin(2.0 * np.pi * u / 150.0 + 0.3) * np.cos(2.0 * np.pi * v / 190.0))


# (id, environment, centre u, centre v, length along axis, width, axis angle deg CCW
#  from east, height above ground at the centre, roof kind, ridge rise for gables)
_BUILDING_TABLE = [
    # open field: low obstructions at its edge
    ("OF-stand", "open_field", 60.0, 124.0, 40.0, 5.0, 0.0, 3.0, "flat", 0.0),
    ("OF-shed", "open_field", 8.0, 8.0, 10.0, 8.0, 0.0, 4.0, "flat", 0.0),
    # low-rise blocks (6-12 m), two of them rotated, two with gable roofs
    ("LR-A", "low_rise", 175.0, 30.0, 30.0, 18.0, 0.0, 9.0, "flat", 0.0),
    ("LR-B", "low_rise", 180.0, 65.0, 28.0, 14.0, 0.0, 6.0, "gable", 3.0),
    ("LR-C", "low_rise", 250.0, 30.0, 40.0, 20.0, 0.0, 12.0, "flat", 0.0),
    ("LR-D", "low_rise", 260.0, 66.0, 24.0, 12.0, 15.0, 7.0, "gable", 3.0),
    ("LR-E", "low_rise", 178.0, 125.0, 32.0, 20.0, 0.0, 10.0, "flat", 0.0),
    ("LR-F", "low_rise", 255.0, 125.0, 36.0, 18.0, -20.0, 8.0, "flat", 0.0),
    # high-rise canyon: two rows of towers along a 15 m street (v 205..220)
    ("HR-S1", "high_rise", 25.0, 192.5, 30.0, 25.0, 0.0, 48.0, "flat", 0.0),
    ("HR-S2", "high_rise", 61.0, 192.5, 30.0, 25.0, 0.0, 55.0, "flat", 0.0),
    ("HR-S3", "high_rise", 97.0, 192.5, 30.0, 25.0, 0.0, 42.0, "flat", 0.0),
    ("HR-S4", "high_rise", 133.0, 192.5, 30.0, 25.0, 0.0, 60.0, "flat", 0.0),
    ("HR-S5", "high_rise", 169.0, 192.5, 30.0, 25.0, 0.0, 45.0, "flat", 0.0),
    ("HR-N1", "high_rise", 25.0, 232.5, 30.0, 25.0, 0.0, 52.0, "flat", 0.0),
    ("HR-N2", "high_rise", 61.0, 232.5, 30.0, 25.0, 0.0, 40.0, "flat", 0.0),
    ("HR-N3", "high_rise", 97.0, 232.5, 30.0, 25.0, 0.0, 58.0, "flat", 0.0),
    ("HR-N4", "high_rise", 133.0, 232.5, 30.0, 25.0, 0.0, 50.0, "flat", 0.0),
    ("HR-N5", "high_rise", 169.0, 232.5, 30.0, 25.0, 0.0, 44.0, "flat", 0.0),
    # courtyard: four wings (20-30 m) around a 20 m x 20 m yard (u 235..255, v 220..240)
    ("TB-S", "tall_buildings", 245.0, 210.0, 60.0, 20.0, 0.0, 24.0, "flat", 0.0),
    ("TB-N", "tall_buildings", 245.0, 250.0, 60.0, 20.0, 0.0, 30.0, "flat", 0.0),
    ("TB-W", "tall_buildings", 225.0, 230.0, 20.0, 20.0, 0.0, 22.0, "flat", 0.0),
    ("TB-E", "tall_buildings", 265.0, 230.0, 20.0, 20.0, 0.0, 27.0, "flat", 0.0),
]


def campus_buildings() -> list[dict]:
    """The campus buildings (a fresh list of new dicts on each call).

    Returns
    -------
    list of dict
        One dict per building, with keys ``id``, ``environment``,
        ``center`` (x, y), ``length_m`` (along ``angle_deg``, counter-clockwise
        from east), ``width_m``, ``angle_deg``, ``corners`` (ndarray, shape (4, 2),
        map x/y counter-clockwise), ``height_m`` (eave height above the ground
        at the centre), ``base_z`` (ground height at the centre), ``roof``
        (``"flat"`` or ``"gable"``), ``roof_z`` (flat roof / eave height),
        ``ridge_z`` (ridge height; equals ``roof_z`` for flat roofs; gable
        ridges run along the length axis).
    """
    out = []
    for bid, env, cu, cv, length, width, ang, h, roof, rise in _BUILDING_TABLE:
        cx, cy = CAMPUS_ORIGIN[0] + cu, CAMPUS_ORIGIN[1] + cv
        base = round(float(campus_ground(cx, cy)), 2)
        a = math.radians(ang)
        ex, ey = math.cos(a), math.sin(a)  # length axis
        nx, ny = -ey, ex  # width axis
        corners = np.array([
            [cx + sl * length / 2 * ex + sw * width / 2 * nx,
             cy + sl * length / 2 * ey + sw * width / 2 * ny]
            for sl, sw in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        out.append({
            "id": bid, "environment": env, "center": (cx, cy),
            "length_m": length, "width_m": width, "angle_deg": ang, "corners": corners,
            "height_m": h, "base_z": base, "roof": roof,
            "roof_z": round(base + h, 2), "ridge_z": round(base + h + rise, 2),
        })
    return out


def _tree_table():
    rows = []
    # a row along the east edge of the sports field
    for k, v in enumerate(np.arange(15.0, 121.0, 15.0)):
        rows.append((f"T-F{k + 1}", 137.0, v))
    # street trees on the west side of the north-south street of the low-rise area
    for k, v in enumerate(np.arange(12.0, 153.0, 14.0)):
        rows.append((f"T-S{k + 1}", 199.0, v))
    # street trees along the east-west street between the low-rise rows
    for k, u in enumerate((232.0, 246.0, 260.0, 274.0, 288.0)):
        rows.append((f"T-E{k + 1}", u, 96.0))
    # a park row along the north edge, behind the canyon and the courtyard
    for k, u in enumerate(np.arange(20.0, 281.0, 20.0)):
        rows.append((f"T-P{k + 1}", u, 282.0))
    trees = []
    for i, (tid, u, v) in enumerate(rows):
        # deterministic, gently varying sizes (no RNG: the table must not depend on numpy)
        radius = 2.6 + 0.8 * (0.5 + 0.5 * math.sin(1.7 * i))
        crown_half_height = 2.5 + 1.0 * (0.5 + 0.5 * math.cos(1.3 * i))
        crown_base = 3.0 + 0.5 * (i % 3)
        trees.append((tid, u, v, radius, crown_half_height, crown_base))
    return trees


def campus_trees() -> list[dict]:
    """The campus trees: ellipsoidal crowns on a trunk.

    Returns
    -------
    list of dict
        Keys ``id``, ``x``, ``y`` (trunk position), ``trunk_radius_m``,
        ``crown_radius_m`` (horizontal semi-axis), ``crown_half_height_m``
        (vertical semi-axis), ``crown_base_m`` (height of the crown's bottom above
        ground), ``ground_z``, ``crown_center_z`` and ``top_z`` (absolute).  Seen
        from above, the surface inside the crown radius ``r < a`` is
        ``crown_center_z + b * sqrt(1 - (r / a)**2)``.
    """
    out = []
    for tid, u, v, a, b, base in _tree_table():
        x, y = CAMPUS_ORIGIN[0] + u, CAMPUS_ORIGIN[1] + v
        g = float(campus_ground(x, y))
        out.append({"id": tid, "x": x, "y": y, "trunk_radius_m": 0.2,
                    "crown_radius_m": a, "crown_half_height_m": b, "crown_base_m": base,
                    "ground_z": g, "crown_center_z": g + base + b, "top_z": g + base + 2 * b})
    return out


def campus_stations() -> list[dict]:
    """The observation stations, mirroring the paper's environments.

    All stand on open ground, at least 3 m from any wall or tree crown, with
    the phone held 1.5 m above the ground.

    Returns
    -------
    list of dict
        Keys ``station_id``, ``x_m``, ``y_m``, ``height_m``, ``environment``.
    """
    table = [
        ("OF1", 70.0, 65.0, "open_field"),        # centre of the sports field
        ("LR1", 220.0, 35.0, "low_rise"),         # street, 10 m west of the 12 m LR-C
        ("LR2", 253.0, 88.0, "low_rise"),         # east-west street between two street trees
        ("HR1", 43.0, 212.5, "high_rise"),        # canyon centreline, at a tower gap
        ("HR2", 133.0, 212.5, "high_rise"),       # canyon centreline, between 60 m / 50 m towers
        ("TB1", 245.0, 230.0, "tall_buildings"),  # centre of the enclosed courtyard
    ]
    return [{"station_id": sid, "x_m": CAMPUS_ORIGIN[0] + u, "y_m": CAMPUS_ORIGIN[1] + v,
             "height_m": 1.5, "environment": env} for sid, u, v, env in table]


def campus_surface(x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic surface of the campus at map coordinates (vectorised).

    Parameters
    ----------
    x, y : array_like
        Map coordinates in EPSG:5186 (broadcast together).

    Returns
    -------
    z_dsm : ndarray, float64
        Height of the first surface seen from above (roof, crown or ground).
    z_dtm : ndarray, float64
        Bare-ground height.
    cls : ndarray, uint8
        ASPRS class of that surface: 2 ground, 5 high vegetation, 6 building.
        Points exactly on a footprint edge count as building.
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    z_dtm = campus_ground(x, y)
    z_dsm = z_dtm.copy()
    cls = np.full(x.shape, CLASS_GROUND, dtype=np.uint8)
    for b in campus_buildings():
        cx, cy = b["center"]
        a = math.radians(b["angle_deg"])
        dx, dy = x - cx, y - cy
        p = dx * math.cos(a) + dy * math.sin(a)  # along the length axis
        q = -dx * math.sin(a) + dy * math.cos(a)  # across
        half_w = b["width_m"] / 2
        inside = (np.abs(p) <= b["length_m"] / 2) & (np.abs(q) <= half_w)
        if not inside.any():
            continue
        if b["roof"] == "gable":
            z_b = b["roof_z"] + (b["ridge_z"] - b["roof_z"]) * (1.0 - np.abs(q) / half_w)
        else:
            z_b = np.full(x.shape, b["roof_z"])
        take = inside & (z_b > z_dsm)
        z_dsm = np.where(take, z_b, z_dsm)
        cls = np.where(take, np.uint8(CLASS_BUILDING), cls)
    for t in campus_trees():
        r2 = ((x - t["x"]) ** 2 + (y - t["y"]) ** 2) / t["crown_radius_m"] ** 2
        inside = r2 < 1.0
        if not inside.any():
            continue
        z_t = t["crown_center_z"] + t["crown_half_height_m"] * np.sqrt(np.clip(1.0 - r2, 0.0, None))
        take = inside & (z_t > z_dsm)
        z_dsm = np.where(take, z_t, z_dsm)
        cls = np.where(take, np.uint8(CLASS_HIGH_VEGETATION), cls)
    return z_dsm, z_dtm, cls


# --------------------------------------------------------------------- point cloud

def check_bbox(bbox):
    """Validate a ``(xmin, ymin, xmax, ymax)`` crop of the campus (default: the whole campus)."""
    if bbox is None:
        return CAMPUS_BOUNDS
    try:
        xmin, ymin, xmax, ymax = (float(v) for v in bbox)
    except (TypeError, ValueError):
        raise ParameterError(f"bbox must be (xmin, ymin, xmax, ymax), got {bbox!r}") from None
    if not (xmin < xmax and ymin < ymax) or not all(map(math.isfinite, (xmin, ymin, xmax, ymax))):
        raise ParameterError(f"bbox must have xmin < xmax and ymin < ymax, got {bbox!r}")
    cx0, cy0, cx1, cy1 = CAMPUS_BOUNDS
    if xmax <= cx0 or xmin >= cx1 or ymax <= cy0 or ymin >= cy1:
        raise ParameterError(f"bbox {bbox!r} does not overlap the campus {CAMPUS_BOUNDS}")
    return xmin, ymin, xmax, ymax


def _quantise(v, offset, rounding=np.round):
    """Snap to the LAS grid as laspy stores and reads it: ``X * scale + offset``."""
    return rounding((v - offset) / LAS_SCALE_M) * LAS_SCALE_M + offset


def campus_point_cloud(*, density_per_m2: float = DENSITY_PER_M2, seed: int = SEED,
                       noise_m: float = NOISE_M,
                       ground_fraction_under_canopy: float = GROUND_FRACTION_UNDER_CANOPY,
                       bbox=None) -> dict[str, np.ndarray]:
    """Simulate a nadir airborne LiDAR / UAV point cloud of the campus.

    Pulses lie on a jittered grid (one per cell of side ``1/sqrt(density)``,
    rounded so that a whole number of cells fits a 10 m tile), so coverage has no
    holes.  Each pulse's first return lies on :func:`campus_surface` plus
    Gaussian noise clipped at 3 sigma.  Over trees, a fraction of the pulses also
    has a second, ground return at the same x/y.

    Parameters
    ----------
    density_per_m2 : float
        Pulse density (> 0); the realised density is
        ``round(10 * sqrt(density_per_m2))**2 / 100``.
    seed : int
        Seed; tile (i, j) uses ``numpy.random.default_rng([seed, i, j])``.
    noise_m : float
        Standard deviation of the height noise (>= 0); clipped at ``3 * noise_m``.
    ground_fraction_under_canopy : float
        Probability, in [0, 1], that a pulse hitting a crown also returns from the ground.
    bbox : (xmin, ymin, xmax, ymax), optional
        Keep only pulses inside this box (half-open: ``xmin <= x < xmax``).  The
        points are exactly those of the full cloud inside it, in the same order.

    Returns
    -------
    dict of ndarray
        ``x``, ``y``, ``z`` (float64, map metres), ``classification`` (uint8),
        ``return_number``, ``number_of_returns`` (uint8), ``intensity`` (uint16).
    """
    positive("density_per_m2", density_per_m2)
    finite("noise_m", noise_m, nonneg=True)
    in_range("ground_fraction_under_canopy", ground_fraction_under_canopy, 0.0, 1.0)
    xmin, ymin, xmax, ymax = check_bbox(bbox)
    n = max(1, round(TILE_M * math.sqrt(density_per_m2)))  # pulses per tile side
    cell = TILE_M / n
    ntiles = int(round(CAMPUS_SIZE_M / TILE_M))
    ox, oy = CAMPUS_ORIGIN
    # Tiles touching the bbox, in row-major order (south to north, west to east).
    i0 = max(0, int(math.floor((xmin - ox) / TILE_M)))
    i1 = min(ntiles, int(math.ceil((xmax - ox) / TILE_M)))
    j0 = max(0, int(math.floor((ymin - oy) / TILE_M)))
    j1 = min(ntiles, int(math.ceil((ymax - oy) / TILE_M)))
    gi, gj = np.meshgrid(np.arange(n), np.arange(n))  # row-major within a tile
    gi, gj = gi.ravel().astype(np.float64), gj.ravel().astype(np.float64)
    xs, ys, e1, e2, pg = [], [], [], [], []
    for j in range(j0, j1):
        for i in range(i0, i1):
            rng = np.random.default_rng([seed, i, j])
            jit = rng.random((n * n, 2))
            xs.append(ox + i * TILE_M + (gi + jit[:, 0]) * cell)
            ys.append(oy + j * TILE_M + (gj + jit[:, 1]) * cell)
            e1.append(rng.standard_normal(n * n))
            e2.append(rng.standard_normal(n * n))
            pg.append(rng.random(n * n))
    # Quantise to the LAS millimetre grid first, so the stored coordinates are
    # exactly where the surface was evaluated (a point 0.4 mm outside a wall
    # must not be stored on it) and where the bbox was applied.
    # (floor keeps pulses of the last tile inside the campus's half-open extent)
    x = _quantise(np.concatenate(xs), ox, np.floor)
    y = _quantise(np.concatenate(ys), oy, np.floor)
    keep = (x >= xmin) & (x < xmax) & (y >= ymin) & (y < ymax)
    x, y = x[keep], y[keep]
    e1 = np.clip(np.concatenate(e1)[keep], -3.0, 3.0) * noise_m
    e2 = np.clip(np.concatenate(e2)[keep], -3.0, 3.0) * noise_m
    pg = np.concatenate(pg)[keep]

    z_dsm, z_dtm, cls = campus_surface(x, y)
    two = (cls == CLASS_HIGH_VEGETATION) & (pg < ground_fraction_under_canopy)
    nret = np.where(two, 2, 1).astype(np.uint8)
    # Each pulse expands to its returns, first return first.
    idx = np.repeat(np.arange(x.size), nret)
    second = np.zeros(idx.size, dtype=bool)
    second[1:] = idx[1:] == idx[:-1]
    z = np.where(second, z_dtm[idx] + e2[idx], z_dsm[idx] + e1[idx])
    c = np.where(second, np.uint8(CLASS_GROUND), cls[idx]).astype(np.uint8)
    intensity = np.select([c == CLASS_BUILDING, c == CLASS_HIGH_VEGETATION],
                          [1800, 700], 1200).astype(np.uint16)
    intensity[second] = 400  # the canopy takes part of the pulse energy
    return {
        "x": x[idx], "y": y[idx], "z": _quantise(z, 0.0),
        "classification": c,
        "return_number": np.where(second, 2, 1).astype(np.uint8),
        "number_of_returns": nret[idx],
        "intensity": intensity,
    }


def sample_paths() -> dict[str, Path]:
    """Paths of the bundled sample files in the repository's ``sample_dem/``.

    Returns
    -------
    dict of pathlib.Path
        ``laz``, ``dsm``, ``dtm``, ``stations``, ``stations_prj``.

    Raises
    ------
    InputFormatError
        If the files are missing (e.g. gisvis installed without the repository):
        regenerate them with ``python sample_dem/make_sample.py`` or
        :func:`gisvis.make_sample.make_sample_scene`.
    """
    paths = {k: _SAMPLE_DIR / v for k, v in FILE_NAMES.items()}
    missing = [p.name for p in paths.values() if not p.is_file()]
    if missing:
        raise InputFormatError(
            f"sample scene files missing in {_SAMPLE_DIR}: {', '.join(missing)}; run "
            "`python sample_dem/make_sample.py` in a gisvis checkout, or call "
            "gisvis.make_sample.make_sample_scene(out_dir) to write them elsewhere")
    return paths


def sample_sessions() -> dict[str, dict]:
    """The bundled simulated phone sessions in ``sample_dem/sessions/``.

    One 5-minute 1 Hz session per environment, at its station of :func:`campus_stations`
    (written by ``python sample_dem/make_sessions.py`` with the ``pixel-like`` phone and
    seed 0).

    Returns
    -------
    dict of str to dict
        Environment (``open_field``, ``low_rise``, ``high_rise``, ``tall_buildings``) ->
        ``station_id``, ``x_m``, ``y_m`` (the antenna, in :data:`CAMPUS_CRS`), ``dir`` and
        the paths of :data:`SESSION_FILES` (``log``, ``nav``, ``truth``, ``labels``,
        ``json``).

    Raises
    ------
    InputFormatError
        If a session file is missing (regenerate them with
        ``python sample_dem/make_sessions.py``).
    """
    stations = {s["station_id"]: s for s in campus_stations()}
    out, missing = {}, []
    for env, sid in SESSION_STATIONS.items():
        folder = _SAMPLE_DIR / "sessions" / env
        files = {k: folder / v for k, v in SESSION_FILES.items()}
        missing += [str(p.relative_to(_SAMPLE_DIR)) for p in files.values() if not p.is_file()]
        out[env] = {"station_id": sid, "x_m": stations[sid]["x_m"], "y_m": stations[sid]["y_m"],
                    "dir": folder, **files}
    if missing:
        raise InputFormatError(
            f"sample sessions missing in {_SAMPLE_DIR}: {', '.join(missing)}; run "
            "`python sample_dem/make_sessions.py` in a gisvis checkout")
    return out
