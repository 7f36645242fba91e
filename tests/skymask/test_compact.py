"""skymask.compact: the GSM1 profile encoding, the compact footprints, svf and shares.

Truth: the values encoded (round trip), the documented byte layout decoded by
hand with struct, SkyMask's own sky_view_factor / footprint, shapely's
Hausdorff distance, and a brute-force Douglas-Peucker property check.
"""

import json
import struct

import numpy as np
import pytest
import shapely

from gisvis.errors import InputFormatError
from gisvis.grid import to_crs
from gisvis.skymask import SkyMask
from gisvis.skymask import compact as C


def random_profiles(n=50, m=360, seed=0):
    rng = np.random.default_rng(seed)
    el = rng.uniform(-90, 90, (n, m))
    dist = rng.uniform(0, 300, (n, m))
    edge = rng.random((n, m)) < 0.3
    el[0, :5] = np.nan
    dist[1, 3:9] = np.nan
    dist[2, :] = np.nan  # nothing seen at all
    return el, dist, edge


def test_profile_round_trip_and_layout():
    el, dist, edge = random_profiles()
    blobs = C.encode_profiles(el, dist, edge)
    assert blobs.shape == (50, C.profile_nbytes(360)) == (50, 2217)
    for i in range(50):
        b = blobs[i].tobytes()
        e2, d2, g2 = C.decode_profile(b)
        np.testing.assert_array_equal(e2, el[i].astype(np.float32))  # float32, NaN kept
        np.testing.assert_array_equal(g2, edge[i])
        fin = np.isfinite(dist[i])
        assert (np.isfinite(d2) == fin).all()
        if fin.any():
            step = np.nanmax(dist[i]) / 65534
            assert np.max(np.abs(d2[fin] - dist[i][fin])) <= step / 2 * (1 + 1e-6)
        # decode again from the bytes by hand, as the docstring lays them out
        magic, n, scale = struct.unpack_from("<4sIf", b)
        assert magic == b"GSM1" and n == 360
        codes = np.frombuffer(b, "<u2", 360, 12 + 4 * 360)
        hand = np.where(codes == 65535, np.nan, codes * np.float64(np.float32(scale)))
        np.testing.assert_array_equal(hand, d2)
        bits = np.unpackbits(np.frombuffer(b, np.uint8, 45, 12 + 6 * 360), bitorder="little")
        np.testing.assert_array_equal(bits[:360].astype(bool), edge[i])
        # and encoding the decoded values gives the same bytes (a fixed point)
        again = C.encode_profiles(e2[None], d2[None], g2[None])[0].tobytes()
        assert again == b


@pytest.mark.parametrize("bad", [b"", b"GSM2" + bytes(2213), b"GSM1" + bytes(100)])
def test_decode_rejects_foreign_bytes(bad):
    with pytest.raises(InputFormatError):
        C.decode_profile(bad)


def test_svf_and_share_equal_skymask_and_counting():
    el, dist, edge = random_profiles(seed=3)
    az = np.arange(360.0)
    svf = C.sky_view_factors(az, el)
    share = C.obstruction_shares(az, el)
    for i in range(len(el)):
        m = SkyMask(az, el[i], dist[i], dist[i], dist[i], dist[i], edge[i], (0, 0, 0))
        assert svf[i] == pytest.approx(m.sky_view_factor(), abs=1e-12)
        ok = np.isfinite(el[i])
        assert share[i] == pytest.approx(np.mean(el[i][ok] > 0), abs=1e-12)


def star_masks(n=40, m=360, seed=5):
    """Ray-mode-like obstruction points: star-shaped around the observer, with straight walls."""
    rng = np.random.default_rng(seed)
    az = np.radians(np.arange(m) * 360.0 / m)
    obs = np.column_stack([rng.uniform(0, 100, n), rng.uniform(0, 100, n), np.zeros(n)])
    d = rng.uniform(5, 300, (n, 1)) * np.ones((n, m))
    for i in range(n):  # walls: a straight line x = const over some azimuths
        k0 = rng.integers(0, m - 60)
        w = rng.uniform(3, 40)
        ks = np.arange(k0, k0 + 50)
        s = np.sin(az[ks])
        ok = s > 0.2
        d[i, ks[ok]] = np.minimum(d[i, ks[ok]], w / s[ok])
        d[i] *= rng.uniform(0.95, 1.05, m) ** (rng.random() < 0.5)  # some noise on half
    x = obs[:, :1] + d * np.sin(az)
    y = obs[:, 1:2] + d * np.cos(az)
    return obs, x, y, d


@pytest.mark.parametrize("tol", [0.5, 1.0, 2.0])
def test_footprints_within_tolerance_of_the_exact_ring_and_valid(tol):
    obs, x, y, d = star_masks()
    got = C.footprints(obs, x, y, d, mode="ray", tol_m=tol)
    for i in range(len(obs)):
        exact = shapely.Polygon(np.column_stack([x[i], y[i]]))
        g = got[i]
        assert g.is_valid and g.geom_type == "Polygon"
        assert g.exterior.is_ccw
        # Douglas-Peucker: every dropped vertex within tol of the kept ring, and the kept
        # vertices are vertices of the exact ring
        assert shapely.hausdorff_distance(g.exterior, exact.exterior) <= tol + 1e-9
        kept = shapely.get_coordinates(g.exterior)[:-1]
        ring = np.column_stack([x[i], y[i]])
        assert all((np.abs(ring - k).sum(axis=1) == 0).any() for k in kept)
        assert g.contains(shapely.Point(obs[i, :2]))
    # fewer vertices than the exact ring (walls are straight)
    assert np.mean(shapely.get_num_coordinates(got)) < 0.8 * 361
    # the WKB written directly is what GEOS writes for the same polygons, bounds too
    wkb, bounds = C.footprint_wkb(obs, x, y, d, mode="ray", tol_m=tol)
    assert list(wkb) == list(shapely.to_wkb(shapely.from_wkb(wkb), byte_order=1))
    np.testing.assert_array_equal(bounds, shapely.bounds(got))


def test_footprint_fallback_for_unknown_points_and_sector_mode():
    obs, x, y, d = star_masks(n=6)
    x[0, 10:20] = np.nan  # unknown obstruction points: exact footprint, simplified
    y[0, 10:20] = np.nan
    d[0, 10:20] = np.nan
    x[1, :] = np.nan  # nothing known: no footprint
    y[1, :] = np.nan
    got = C.footprints(obs, x, y, d, mode="ray", tol_m=1.0)
    m = SkyMask(np.arange(360.0), np.zeros(360), d[0], x[0], y[0], np.zeros(360),
                np.zeros(360, bool), tuple(obs[0]))
    assert shapely.hausdorff_distance(got[0], m.footprint()) <= 1.0 + 1e-9
    assert got[1] is None
    sec = C.footprints(obs, x, y, d, mode="sector", tol_m=1.0)  # no star assumption
    for i in (2, 3, 4, 5):
        assert sec[i].is_valid
        assert shapely.hausdorff_distance(sec[i], shapely.Polygon(
            np.column_stack([x[i], y[i]]))) <= 1.0 + 1e-9


def test_mask_from_row_rebuilds_the_obstruction_points():
    """Ray geometry: x, y on the ray at dist (grid azimuth az - convergence), z from el."""
    rng = np.random.default_rng(9)
    az = np.arange(0.0, 360.0, 2.0)
    d = rng.uniform(1, 200, az.size)
    conv = 1.7
    a = np.radians(az - conv)
    obs = (1000.0, 2000.0, 12.0)
    zc = rng.uniform(0, 40, az.size)
    el = np.degrees(np.arctan2(zc - obs[2], d))
    prof = C.encode_profiles(el[None], d[None], np.zeros((1, az.size), bool))[0].tobytes()
    params = {"step_deg": 2.0, "max_distance_m": 300.0, "mode": "ray", "curvature": False}
    rec = json.loads(json.dumps(C.format_record(params, az, to_crs("EPSG:28992"), 1.0,
                                                layers=["skymask_footprint"])))
    row = {"station_id": "s", "obs_x_m": obs[0], "obs_y_m": obs[1], "obs_z_m": obs[2],
           "obs_h_m": 1.5, "z_given": False, "conv_deg": conv, "profile": prof}
    m = C.mask_from_row(row, rec)
    step = d.max() / 65534
    np.testing.assert_allclose(m.x_m, obs[0] + d * np.sin(a), atol=step)
    np.testing.assert_allclose(m.y_m, obs[1] + d * np.cos(a), atol=step)
    # z = obs_z + dist tan(el): off by the distance step times tan(el), plus float32 el
    t = np.radians(el)
    bound = step * np.abs(np.tan(t)) + d * 1e-6 / np.cos(t) ** 2 + 1e-9
    assert (np.abs(m.z_m - zc) <= bound).all()
    assert m.params["convergence_deg"] == conv and m.params["step_deg"] == 2.0
    with pytest.raises(InputFormatError, match="newer"):
        C.read_format_record(dict(rec, version=99))
    with pytest.raises(InputFormatError):
        C.read_format_record(b"{not json")
