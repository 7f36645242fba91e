"""``gisvis horizon``: sky masks of one point, of a station table, of a candidate grid.

Layer 11 (faces): thin click wrappers over :func:`gisvis.horizon.compute_horizon`,
:func:`gisvis.batch.horizons.horizon_batch` and :func:`gisvis.horizon.horizon_grid`;
each flag is the parameter's name with dashes (``--observer-height-m``,
``--step-deg``, ``--max-distance-m``, ``--half-width-m``, ``--spacing-m``;
the old ``--height``, ``--step``, ``--max-distance``, ``--half-width``,
``--spacing``, ``--glyph-scale`` still work and warn).
"""

from __future__ import annotations

from pathlib import Path

import click

from gisvis.cli.options import (candidate_grid_options, crs_opt, executor_options,
                                open_executor, option, output_opt,
                                overwrite_opt, progress_enabled, quiet_opt, resume_opt,
                                sweep_options, wraps_api)

_MASK_EXTS = (".csv", ".gpkg", ".geojson", ".ply", ".vtk", ".vtp")

_sweep_options = sweep_options(mode="ray", edges=True)
scale_opt = option("--scale-m", "scale_m", old="--glyph-scale", type=float, default=None,
                   help="Sky-plot glyph radius, m (.gpkg/.geojson; default 10).")


@click.group("horizon")
def horizon():
    """Horizons (sky masks) from a DSM."""


@wraps_api("gisvis.horizon.sweep:compute_horizon", "gisvis.skymask.mask:SkyMask.write",
           "gisvis.skymask.mask:SkyMask.write_geojson")
@horizon.command("point")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.option("--x", "x", type=float, required=True, help="Observer x (DSM CRS).")
@click.option("--y", "y", type=float, required=True, help="Observer y (DSM CRS).")
@click.option("--z", "z", type=float, default=None,
              help="Absolute eye height (default DSM + --observer-height-m).")
@_sweep_options
@click.option("--station-id", "station_id", default="", help="Station id stored in the outputs.")
@scale_opt
@output_opt
@overwrite_opt
@quiet_opt
@click.pass_context
def point(ctx, dsm, x, y, z, observer_height_m, step_deg, max_distance_m, mode, edge_policy,
          north, curvature, refraction_coeff, station_id, scale_m, output, overwrite, quiet):
    """Sky mask of one observer; OUTPUT .csv, .gpkg, .geojson, .ply, .vtk or .vtp."""
    from gisvis.errors import ParameterError
    from gisvis.horizon import compute_horizon
    from gisvis.provenance import check_output

    ext = Path(output).suffix.lower()
    if ext not in _MASK_EXTS:
        raise ParameterError(f"{output}: output must end in one of {', '.join(_MASK_EXTS)}")
    check_output(output, overwrite)
    mask = compute_horizon(dsm, x, y, z=z, observer_height_m=observer_height_m, step_deg=step_deg,
                           max_distance_m=max_distance_m, mode=mode, edge_policy=edge_policy,
                           north=north, curvature=curvature, refraction_coeff=refraction_coeff,
                           station_id=station_id)
    kw = {"scale_m": scale_m} if (scale_m is not None and ext in (".gpkg", ".geojson")) else {}
    mask.write(output, overwrite=overwrite, **kw)
    if progress_enabled(ctx, quiet):
        click.echo(f"{output}: {mask.n} azimuths, sky view factor {mask.sky_view_factor():.4f}")


@wraps_api("gisvis.batch.horizons:horizon_batch")
@horizon.command("batch")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.argument("stations", type=click.Path(dir_okay=False))
@crs_opt
@_sweep_options
@click.option("--chunk-size", "chunk_size", type=int, default=None,
              help="Stations per partition at most (one DSM window and one checkpoint each); "
                   "default automatic (gisvis.batch.partition.auto_tiling).")
@click.option("--block-size-m", "block_size_m", type=float, default=None,
              help="Side of the square station tiles, m; default automatic: 4 x "
                   "max-distance-m within --memory-mb.")
@click.option("--memory-mb", "memory_mb", type=float, default=400.0, show_default=True,
              help="Budget of one partition's DSM window and results (automatic tiling).")
@scale_opt
@output_opt
@overwrite_opt
@resume_opt
@executor_options
@quiet_opt
@click.pass_context
def batch(ctx, dsm, stations, crs, observer_height_m, step_deg, max_distance_m, mode,
          edge_policy, north, curvature, refraction_coeff, chunk_size, block_size_m, memory_mb,
          scale_m, output, overwrite, resume, executor, quiet):
    """Sky masks of every station of STATIONS (CSV or point file) into one .gpkg or .parquet.

    Without --executor the stations run in this process (numba threads); a
    rerun after an interruption resumes from OUTPUT.work/.
    """
    from gisvis.batch.horizons import horizon_batch

    show = progress_enabled(ctx, quiet)
    with open_executor(executor, show) as ex:
        summary = horizon_batch(dsm, stations, output, crs=crs,
                                observer_height_m=observer_height_m, step_deg=step_deg,
                                max_distance_m=max_distance_m, mode=mode,
                                edge_policy=edge_policy, north=north, curvature=curvature,
                                refraction_coeff=refraction_coeff, overwrite=overwrite,
                                resume=resume, chunk_size=chunk_size, block_size_m=block_size_m,
                                memory_mb=memory_mb, progress=show, scale_m=scale_m,
                                executor=ex)
    if show:
        click.echo(f"{summary.output}: written; {summary.line()}")


@wraps_api("gisvis.horizon.candidates:horizon_grid", "gisvis.horizon.candidates:HorizonGrid.save")
@horizon.command("grid")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.option("--x", "x", type=float, required=True, help="Centre x (DSM CRS).")
@click.option("--y", "y", type=float, required=True, help="Centre y (DSM CRS).")
@candidate_grid_options
@_sweep_options
@output_opt
@overwrite_opt
@quiet_opt
@click.pass_context
def grid(ctx, dsm, x, y, half_width_m, spacing_m, observer_height_m, step_deg, max_distance_m,
         mode, edge_policy, north, curvature, refraction_coeff, output, overwrite, quiet):
    """Horizons of a square grid of candidate positions; OUTPUT .npz or .nc."""
    from gisvis.errors import ParameterError
    from gisvis.horizon import horizon_grid
    from gisvis.provenance import check_output

    if Path(output).suffix not in (".npz", ".nc"):
        raise ParameterError(f"{output}: output must end in .npz or .nc")
    check_output(output, overwrite)
    hg = horizon_grid(dsm, x, y, half_width_m=half_width_m, spacing_m=spacing_m,
                      observer_height_m=observer_height_m, step_deg=step_deg,
                      max_distance_m=max_distance_m, mode=mode, edge_policy=edge_policy,
                      north=north, curvature=curvature, refraction_coeff=refraction_coeff)
    hg.save(output, overwrite=overwrite)
    if progress_enabled(ctx, quiet):
        click.echo(f"{output}: {hg.valid.sum()} of {hg.valid.size} nodes valid")
