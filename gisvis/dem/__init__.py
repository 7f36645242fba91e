"""DEM stage: point cloud -> Delaunay TIN -> DEM/DSM raster (paper section 2.4).

>>> from gisvis.dem import build_dem
>>> build_dem("tile.laz", "dsm.tif", res_m=0.5, crs="EPSG:28992", max_edge_m=5)  # doctest: +SKIP
"""

from gisvis.dem.build import AUTO_TILE_POINTS, METHODS, build_dem, points_to_dem, tin_to_raster
from gisvis.dem.tin import DEDUP_METHODS, TIN, build_tin, dedup_points

__all__ = ["TIN", "build_tin", "dedup_points", "tin_to_raster", "points_to_dem", "build_dem",
           "METHODS", "DEDUP_METHODS", "AUTO_TILE_POINTS"]
