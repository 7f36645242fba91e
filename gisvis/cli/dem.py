"""``gisvis dem``: point cloud -> TIN -> DEM/DSM GeoTIFF (thin wrapper over gisvis.dem)."""

from __future__ import annotations

import click

from .options import crs_opt, overwrite_opt, progress_enabled, quiet_opt


def _parse_classes(ctx, param, value):
    if value is None:
        return None
    try:
        return [int(v) for v in value.replace(" ", "").split(",") if v != ""]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated integers, got {value!r}") from None


@click.group("dem")
def dem():
    """Digital elevation models from point clouds."""


@dem.command("build")
@click.argument("input", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Output GeoTIFF.")
@click.option("--res", "res_m", type=float, default=0.5, show_default=True,
              help="Cell size in metres.")
@crs_opt
@click.option("--method", type=click.Choice(["tin", "max"]), default="tin", show_default=True,
              help="tin: linear interpolation on the Delaunay TIN; max: highest point per cell.")
@click.option("--classes", callback=_parse_classes, default=None,
              help="Keep only these ASPRS classes, e.g. 2,6 (ground, building).")
@click.option("--max-edge", "max_edge_m", type=float, default=None,
              help="Triangles with a longer edge (m) become nodata (gaps, water).")
@click.option("--dedup", type=click.Choice(["max", "min", "mean"]), default="max",
              show_default=True, help="Height kept where points share x, y.")
@click.option("--tile-size", "tile_size_m", type=float, default=None,
              help="Process in tiles of this size (m), for clouds larger than memory.")
@click.option("--workers", type=int, default=None,
              help="Processes for triangulation (default 1; identical result).")
@click.option("--cog", is_flag=True, default=False, help="Write a Cloud Optimized GeoTIFF.")
@click.option("--tin-output", "tin_output", type=click.Path(dir_okay=False), default=None,
              help="Also save the TIN mesh (.ply, .vtk or .vtp).")
@overwrite_opt
@quiet_opt
@click.pass_context
def build(ctx, input, output, res_m, crs, method, classes, max_edge_m, dedup, tile_size_m,
          workers, cog, tin_output, overwrite, quiet):
    """Build a DEM/DSM GeoTIFF from a LAS/LAZ/PLY/XYZ point cloud INPUT."""
    from ..dem import build_dem

    path = build_dem(input, output, res_m=res_m, crs=crs, method=method, classes=classes,
                     max_edge_m=max_edge_m, dedup=dedup, tile_size_m=tile_size_m, cog=cog,
                     overwrite=overwrite, quiet=not progress_enabled(ctx, quiet),
                     tin_output=tin_output, workers=workers)
    if progress_enabled(ctx, quiet):
        click.echo(f"wrote {path}", err=True)
