"""gisvis.geo against independent references: closed-form WGS 84, pyproj called directly,
the transverse Mercator convergence series, and finite differences of the projection."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from pyproj import CRS, Proj, Transformer

from gisvis import geo
from gisvis.errors import CoverageError, CRSError

A, E2 = 6378137.0, 6.69437999014e-3
B = A * math.sqrt(1 - E2)


def _ecef_closed_form(lat_deg, lon_deg, h_m):
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    return ((n + h_m) * np.cos(lat) * np.cos(lon), (n + h_m) * np.cos(lat) * np.sin(lon),
            (n * (1 - E2) + h_m) * np.sin(lat))


def _pyproj_convergence(crs, x, y):
    crs = CRS(crs)
    lon, lat = Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True).transform(x, y)
    return float(Proj(crs).get_factors(lon, lat).meridian_convergence)


def test_equator_pole_and_height_are_the_ellipsoid_axes():
    x, y, z = geo.geodetic_to_ecef([0.0, 90.0, 0.0], [0.0, 0.0, 90.0], [0.0, 0.0, 100.0])
    np.testing.assert_allclose(x, [A, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(y, [0.0, 0.0, A + 100.0], atol=1e-6)
    np.testing.assert_allclose(z, [0.0, B, 0.0], atol=1e-6)


def test_geodetic_to_ecef_matches_the_closed_form():
    rng = np.random.default_rng(1)
    lat, lon = rng.uniform(-89.9, 89.9, 500), rng.uniform(-180, 180, 500)
    h = rng.uniform(-500, 30e6, 500)
    np.testing.assert_allclose(np.column_stack(geo.geodetic_to_ecef(lat, lon, h)),
                               np.column_stack(_ecef_closed_form(lat, lon, h)), rtol=0, atol=1e-6)


def test_ecef_round_trip_and_the_bowring_kernel_agree():
    """Near the Earth, within 1e-9 deg / 1e-6 m of the closed-form Bowring latitude that
    the former gnss.wls copy (and the WLS kernel today) use."""
    rng = np.random.default_rng(2)
    lat, lon, h = rng.uniform(-89, 89, 1000), rng.uniform(-180, 180, 1000), rng.uniform(-100, 9000, 1000)
    x, y, z = _ecef_closed_form(lat, lon, h)
    la, lo, hh = geo.ecef_to_geodetic(x, y, z)
    np.testing.assert_allclose(la, lat, atol=1e-9)
    np.testing.assert_allclose(lo, lon, atol=1e-9)
    np.testing.assert_allclose(hh, h, atol=1e-6)
    p = np.hypot(x, y)
    ep2 = E2 / (1 - E2)
    th = np.arctan2(z * A, p * B)
    lat_b = np.degrees(np.arctan2(z + ep2 * B * np.sin(th) ** 3, p - E2 * A * np.cos(th) ** 3))
    np.testing.assert_allclose(la, lat_b, atol=1e-9)


def test_ecef_to_geodetic_passes_nan_through():
    assert all(math.isnan(v) for v in geo.ecef_to_geodetic(np.nan, 1.0, 2.0))


def test_crs_round_trip_matches_pyproj():
    x, y, h = 155000.0, 463000.0, 40.0  # Amersfoort, RD New
    ecef = geo.crs_to_ecef(x, y, h, "EPSG:28992")
    lon, lat = Transformer.from_crs("EPSG:28992", "EPSG:4326", always_xy=True).transform(x, y)
    np.testing.assert_allclose(ecef, _ecef_closed_form(lat, lon, h), atol=1e-6)
    np.testing.assert_allclose(geo.ecef_to_crs(*ecef, "EPSG:28992"), (x, y, h), atol=1e-6)


@pytest.mark.parametrize("crs,x,y", [("EPSG:28992", 85000.0, 447500.0),   # Delft, RD New
                                     ("EPSG:5186", 200000.0, 550000.0),   # Korea central belt
                                     ("EPSG:3007", 150000.0, 6400000.0),  # Sweden, SWEREF 99 12 00
                                     ("EPSG:32631", 600000.0, 5800000.0)])  # UTM 31N
def test_meridian_convergence_is_pyprojs(crs, x, y):
    got = geo.meridian_convergence(crs, [x, x + 50.0], [y, y])
    assert got.shape == (2,)
    assert got[0] == _pyproj_convergence(crs, x, y)
    assert got[1] == _pyproj_convergence(crs, x + 50.0, y)


def test_utm_convergence_follows_the_transverse_mercator_series():
    # gamma = dl sin(phi) [1 + dl^2 cos^2(phi) (1 + 3 eta^2 + 2 eta^4) / 3], eta^2 = e'^2 cos^2 phi
    lat, lon = 52.0, 5.5  # UTM 31N, central meridian 3 E
    x, y = Transformer.from_crs("EPSG:4326", "EPSG:32631", always_xy=True).transform(lon, lat)
    phi, dl = math.radians(lat), math.radians(lon - 3.0)
    eta2 = E2 / (1 - E2) * math.cos(phi) ** 2
    series = math.degrees(dl * math.sin(phi) * (1 + dl ** 2 * math.cos(phi) ** 2
                                                * (1 + 3 * eta2 + 2 * eta2 ** 2) / 3))
    assert geo.meridian_convergence("EPSG:32631", x, y)[0] == pytest.approx(series, abs=1e-6)
    xc, yc = Transformer.from_crs("EPSG:4326", "EPSG:32631", always_xy=True).transform(3.0, lat)
    assert geo.meridian_convergence("EPSG:32631", xc, yc)[0] == pytest.approx(0.0, abs=1e-12)


def test_grid_bearing_of_true_north_is_minus_the_convergence():
    """A point a little north along the meridian (in the CRS's own datum) lies on the grid
    bearing ``-gamma``: the true -> grid turn."""
    crs = CRS("EPSG:28992")
    x0, y0 = 85000.0, 447500.0
    to_ll = Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True)
    to_xy = Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    lon, lat = to_ll.transform(x0, y0)
    (x1, x2), (y1, y2) = to_xy.transform([lon, lon], [lat + 1e-5, lat - 1e-5])
    bearing = math.degrees(math.atan2(x1 - x2, y1 - y2))
    assert bearing > 0.5  # Delft lies west of RD's central meridian
    assert float(geo.true_to_grid_az(0.0, crs, x0, y0)) == pytest.approx(bearing, abs=1e-6)


def test_true_and_grid_azimuths_are_inverse_turns():
    az = np.array([0.0, 10.0, 359.5])
    conv = _pyproj_convergence("EPSG:28992", 85000.0, 447500.0)
    grid = geo.true_to_grid_az(az, "EPSG:28992", 85000.0, 447500.0)
    np.testing.assert_array_equal(grid, az - conv)
    np.testing.assert_allclose(geo.grid_to_true_az(grid, "EPSG:28992", 85000.0, 447500.0), az,
                               atol=1e-12)


def test_fresh_crs_objects_never_get_a_dropped_ones_numbers():
    # CRS objects are cached by id; made and dropped in turn, a new object may sit where an
    # old one was, and must still get its own CRS's convergence (pyproj's, computed here).
    codes = ["EPSG:32631", "EPSG:32632", "EPSG:32633"] * 30
    for i, code in enumerate(codes):
        crs = CRS(code)
        x, y = 500000.0 + 1000.0 * i, 5800000.0
        assert geo.meridian_convergence(crs, [x], [y])[0] == _pyproj_convergence(code, x, y)
        del crs


def test_convergence_needs_a_projected_crs():
    with pytest.raises(CRSError, match="projected"):
        geo.meridian_convergence("EPSG:4326", 5.0, 52.0)
    with pytest.raises(CRSError, match="no CRS"):
        geo.meridian_convergence(None, 5.0, 52.0)


def test_threads_get_the_same_numbers():
    want = geo.meridian_convergence("EPSG:28992", [85000.0], [447500.0])[0]
    got = []

    def work():
        got.append((geo.meridian_convergence("EPSG:28992", [85000.0], [447500.0])[0],
                    geo.ecef_to_geodetic(3.9e6, 3.0e5, 5.0e6)[0]))

    ts = [threading.Thread(target=work) for _ in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert [g[0] for g in got] == [want] * 4
    assert len({g[1] for g in got}) == 1


def test_transform_xy_is_pyprojs_always_xy_transform():
    lon, lat = np.array([4.36, 4.37]), np.array([52.0, 52.01])
    want = Transformer.from_crs("EPSG:4326", "EPSG:28992", always_xy=True).transform(lon, lat)
    got = geo.transform_xy(lon, lat, "EPSG:4326", CRS("EPSG:28992"))
    np.testing.assert_array_equal(got, want)
    back = geo.transform_xy(*got, "EPSG:28992", "EPSG:4326")
    np.testing.assert_allclose(back, (lon, lat), atol=1e-9)


# -- coordinates at the door: the CRS's area of use (issue #17) --------------------------------
def test_area_of_use_bounds_are_pyprojs_area_widened():
    a = CRS("EPSG:28992").area_of_use
    w, s, e, n = geo.area_of_use_bounds("EPSG:28992")
    dx, dy = max(1.0, 0.5 * (a.east - a.west)), max(1.0, 0.5 * (a.north - a.south))
    assert (w, s, e, n) == pytest.approx((a.west - dx, a.south - dy, a.east + dx, a.north + dy))
    assert geo.area_of_use_bounds("EPSG:4326") == (-180.0, -90.0, 360.0, 90.0)


def test_lat_lon_for_a_geographic_crs_names_the_order_and_the_swap():
    # the case: --truth LAT,LON with --truth-crs EPSG:4326 (Mountain View)
    with pytest.raises(CoverageError) as e:
        geo.check_in_area_of_use(37.4221, -122.0841, "EPSG:4326", what="truth (--truth)")
    msg = str(e.value)
    assert "X,Y = lon,lat" in msg and "-122.084,37.4221 is inside" in msg and "--truth" in msg
    assert geo.check_in_area_of_use(-122.0841, 37.4221, "EPSG:4326") == (-122.0841, 37.4221)


def test_swapped_easting_northing_and_a_wrong_crs():
    x, y = 85000.0, 447500.0  # Delft in RD New
    assert geo.check_in_area_of_use(x, y, "EPSG:28992") == (x, y)
    # the same point swapped lands in the Atlantic / off the area: refused, the swap suggested
    with pytest.raises(CoverageError, match="X,Y = easting,northing.*swapped, 85000,447500 is inside"):
        geo.check_in_area_of_use(y, x, "EPSG:28992")
    # lon/lat degrees given to a projected CRS: outside, swapped too
    with pytest.raises(CoverageError, match="outside too: is it the right CRS"):
        geo.check_in_area_of_use(4.37, 52.0, "EPSG:28992")
    with pytest.raises(CoverageError, match="not a finite point"):
        geo.check_in_area_of_use(float("nan"), 52.0, "EPSG:4326")
    # independent: pyproj says the refused point is far outside the area of use
    lon, lat = Transformer.from_crs("EPSG:28992", "EPSG:4326", always_xy=True).transform(y, x)
    a = CRS("EPSG:28992").area_of_use
    assert not (a.west - 2 <= lon <= a.east + 2 and a.south - 1.5 <= lat <= a.north + 1.5)
