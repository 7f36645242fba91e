"""``gisvis dem``: point cloud -> TIN -> DEM/DSM GeoTIFF.

Layer 11 (faces): a thin wrapper over :func:`gisvis.dem.build_dem` and, with
``--streamed``, :func:`gisvis.batch.dem_streamed.build_dem_streamed`.  Each flag
is the parameter's name with dashes (``--res-m``, ``--max-edge-m``,
``--tile-size-m``, ``--buffer-m``); the old ``--res``, ``--max-edge``,
``--tile-size`` and ``--buffer`` still work and warn.
"""

from __future__ import annotations

import click

from gisvis.cli.options import (crs_opt, executor_options, old_workers_executor, open_executor,
                                option, output_option, overwrite_opt, progress_enabled,
                                quiet_opt, resume_opt, wraps_api)


def _parse_bounds(ctx, param, value):
    if value is None:
        return None
    try:
        v = tuple(float(t) for t in value.split(","))
    except ValueError:
        v = ()
    if len(v) != 4:
        raise click.BadParameter(f"expected XMIN,YMIN,XMAX,YMAX (four numbers), got {value!r}")
    return v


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


@wraps_api("gisvis.dem.build:build_dem", "gisvis.batch.dem_streamed:build_dem_streamed")
@dem.command("build")
@click.argument("input", type=click.Path(dir_okay=False))
@output_option("Output GeoTIFF.")
@option("--res-m", "res_m", old="--res", type=float, default=0.5, show_default=True,
        help="Cell size in metres.")
@crs_opt
@click.option("--method", type=click.Choice(["tin", "max"]), default="tin", show_default=True,
              help="tin: linear interpolation on the Delaunay TIN; max: highest point per cell.")
@click.option("--classes", callback=_parse_classes, default=None,
              help="Keep only these ASPRS classes, e.g. 2,6 (ground, building).")
@option("--max-edge-m", "max_edge_m", old="--max-edge", type=float, default=None,
        help="Triangles with a longer edge (m) become nodata (gaps, water).")
@click.option("--dedup", type=click.Choice(["max", "min", "mean"]), default="max",
              show_default=True, help="Height kept where points share x, y.")
@option("--tile-size-m", "tile_size_m", old="--tile-size", type=float, default=None,
        help="Process in tiles of this size (m), for clouds larger than memory.")
@click.option("--workers", type=int, default=None,
              help="Processes for triangulation (default: every core, at most 4, from "
                   "300 000 points on; 1 = one process; identical result).  With "
                   "--streamed deprecated: use --executor processes:N.")
@click.option("--streamed", is_flag=True, default=False,
              help="Stream the cloud through per-tile spill files (bounded memory for 10^8 "
                   "points; gisvis.batch.dem_streamed.build_dem_streamed); --tile-size-m default 250.")
@option("--buffer-m", "buffer_m", old="--buffer", type=float, default=None,
        help="With --streamed: points beyond each tile edge in its TIN, m (default "
             "max(10 x spacing, 4 x res, 3 x max-edge)).")
@executor_options(old_workers=False)
@resume_opt
@click.option("--bounds", callback=_parse_bounds, default=None, metavar="XMIN,YMIN,XMAX,YMAX",
              help="Read and grid only the points in this window (CRS units; COPC reads only "
                   "the octree nodes it meets).")
@click.option("--keep-noise", "keep_noise", is_flag=True, default=False,
              help="Keep ASPRS noise classes 7 and 18 (dropped by default).")
@click.option("--z-min", "z_min", type=float, default=None,
              help="Drop points below this height (the cloud's vertical units).")
@click.option("--z-max", "z_max", type=float, default=None,
              help="Drop points above this height (the cloud's vertical units).")
@click.option("--outlier-k", "outlier_k", type=int, default=None,
              help="Statistical outlier filter (as PDAL filters.outlier) with this many "
                   "neighbours, e.g. 8; off by default.")
@click.option("--outlier-std", "outlier_std", type=float, default=2.0, show_default=True,
              help="Outlier threshold: mean neighbour distance above mean + this many "
                   "standard deviations.")
@click.option("--cog", is_flag=True, default=False, help="Write a Cloud Optimized GeoTIFF.")
@click.option("--tin-output", "tin_output", type=click.Path(dir_okay=False), default=None,
              help="Also save the TIN mesh (.ply, .vtk or .vtp).")
@overwrite_opt
@quiet_opt
@click.pass_context
def build(ctx, input, output, res_m, crs, method, classes, max_edge_m, dedup, tile_size_m,
          workers, streamed, buffer_m, executor, resume, bounds, keep_noise, z_min, z_max,
          outlier_k, outlier_std, cog, tin_output, overwrite, quiet):
    """Build a DEM/DSM GeoTIFF from a LAS/LAZ/PLY/XYZ point cloud INPUT."""
    from gisvis.dem import build_dem
    from gisvis.errors import ParameterError

    filters = dict(keep_noise=keep_noise, z_min=z_min, z_max=z_max, outlier_k=outlier_k,
                   outlier_std=outlier_std)
    if streamed:
        return _build_streamed(ctx, input, output, res_m, crs, method, classes, max_edge_m, dedup,
                               tile_size_m, workers, buffer_m, executor, resume, cog, tin_output,
                               overwrite, quiet, bounds, filters)
    for flag, v in (("--buffer-m", buffer_m), ("--executor", executor),
                    ("--no-resume", None if resume else False)):
        if v is not None:  # only the streamed build has a checkpoint to resume
            raise ParameterError(f"{flag} needs --streamed")
    path = build_dem(input, output, res_m=res_m, crs=crs, method=method, classes=classes,
                     max_edge_m=max_edge_m, dedup=dedup, tile_size_m=tile_size_m, cog=cog,
                     overwrite=overwrite, quiet=not progress_enabled(ctx, quiet),
                     tin_output=tin_output, workers=workers, bounds=bounds, **filters)
    if progress_enabled(ctx, quiet):
        click.echo(f"wrote {path}", err=True)


def _build_streamed(ctx, input, output, res_m, crs, method, classes, max_edge_m, dedup,
                    tile_size_m, workers, buffer_m, executor, resume, cog, tin_output, overwrite,
                    quiet, bounds, filters):
    """``--streamed``: :func:`gisvis.batch.dem_streamed.build_dem_streamed` (tiles in-process or on dask)."""
    from gisvis.batch.dem_streamed import build_dem_streamed
    from gisvis.errors import ParameterError

    if tin_output is not None:
        raise ParameterError("--tin-output is not available with --streamed (no whole TIN)")
    if filters["outlier_k"] is not None:
        raise ParameterError("--outlier-k needs the whole cloud in memory; it is not available "
                             "with --streamed")
    if workers is not None:  # with --streamed, --workers used to mean a local dask cluster
        executor = old_workers_executor(ctx, workers)
    show = progress_enabled(ctx, quiet)
    with open_executor(executor, show) as ex:
        summary = build_dem_streamed(input, output, res_m=res_m, crs=crs, method=method,
                                     classes=classes, max_edge_m=max_edge_m, dedup=dedup,
                                     tile_size_m=250.0 if tile_size_m is None else tile_size_m,
                                     buffer_m=buffer_m, cog=cog, overwrite=overwrite,
                                     resume=resume, executor=ex, progress=show, bounds=bounds,
                                     keep_noise=filters["keep_noise"], z_min=filters["z_min"],
                                     z_max=filters["z_max"])
    if show:
        if summary.filter_line:
            click.echo(summary.filter_line, err=True)
        click.echo(f"wrote {summary.output}; {summary.line('points')}", err=True)
