"""DEM engine (layer 4): point cloud -> Delaunay TIN -> DEM/DSM raster (paper section 2.4).

* :mod:`gisvis.dem.tin` -- :class:`TIN`, :func:`build_tin` (Triangle on a local origin),
  :func:`dedup_points`.
* :mod:`gisvis.dem.build` -- :func:`build_dem` (file -> GeoTIFF/COG, tiled with buffers),
  :func:`points_to_dem`, :func:`tin_to_raster`.

It reads clouds through :mod:`gisvis.pointcloud` and writes through :mod:`gisvis.io`; the
streamed city-size build is :func:`gisvis.batch.build_dem_streamed`.  Names load on first use.

>>> from gisvis.dem import build_dem
>>> build_dem("tile.laz", "dsm.tif", res_m=0.5, crs="EPSG:28992", max_edge_m=5)  # doctest: +SKIP
"""

from gisvis._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "TIN": "tin", "build_tin": "tin", "dedup_points": "tin", "DEDUP_METHODS": "tin",
    "tin_to_raster": "build", "points_to_dem": "build", "build_dem": "build",
    "METHODS": "build", "AUTO_TILE_POINTS": "build",
}, submodules=("tin", "build"))
