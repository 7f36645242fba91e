"""Regenerate the bundled sample scene in this folder.

    python sample_dem/make_sample.py [--analytic]

Writes campus.laz, campus_dsm.tif, campus_dtm.tif, stations.csv and
stations.prj with the committed defaults of :mod:`gisvis.sample` (fixed seed),
replacing the existing files.  The rasters are built from the LAZ by the DEM
stage (gisvis.dem.build.build_dem); ``--analytic`` samples the analytic surface
instead (for use without the DEM stage).
"""

import sys
from pathlib import Path

from gisvis.make_sample import make_sample_scene


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    source = "analytic" if "--analytic" in argv else "pointcloud"
    here = Path(__file__).resolve().parent
    paths = make_sample_scene(here, dsm_source=source, overwrite=True, quiet=False)
    for key, p in paths.items():
        print(f"{key:13s} {p.name:16s} {p.stat().st_size / 1e6:6.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
