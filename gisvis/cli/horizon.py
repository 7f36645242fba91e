"""``gisvis horizon``: sky masks of one point, of a station table, of a candidate grid.

Thin wrappers: each option maps to the parameter of the same meaning of
:func:`gisvis.horizon.compute_horizon`, :func:`gisvis.batch.horizons.horizon_batch`
and :func:`gisvis.horizon.horizon_grid` (``--height`` -> ``observer_height_m``,
``--step`` -> ``step_deg``, ``--max-distance`` -> ``max_distance_m``,
``--half-width`` -> ``half_width_m``, ``--spacing`` -> ``spacing_m``).
"""

from __future__ import annotations

from pathlib import Path

import click

from gisvis.cli.options import (crs_opt, echo_dashboard, executor_options, output_opt, overwrite_opt,
                      progress_enabled, quiet_opt, resume_opt)

_MASK_EXTS = (".csv", ".gpkg", ".geojson", ".ply", ".vtk", ".vtp")


def _sweep_options(f):
    """Options shared by every horizon command (same names as the Python API)."""
    opts = [
        click.option("--height", "observer_height_m", type=float, default=1.5, show_default=True,
                     help="Eye height above the DSM surface, m."),
        click.option("--step", "step_deg", type=float, default=1.0, show_default=True,
                     help="Azimuth step, degrees (must divide 360)."),
        click.option("--max-distance", "max_distance_m", type=float, default=300.0,
                     show_default=True, help="Range of the horizon search, m."),
        click.option("--mode", type=click.Choice(["ray", "sector"]), default="ray",
                     show_default=True, help="Single rays or maxima over azimuth sectors."),
        click.option("--edge-policy", "edge_policy",
                     type=click.Choice(["ignore", "zero", "unknown"]), default="ignore",
                     show_default=True, help="Elevation where the search leaves the DSM."),
        click.option("--north", type=click.Choice(["grid", "true"]), default="grid",
                     show_default=True, help="Azimuth reference."),
        click.option("--curvature/--no-curvature", default=False, show_default=True,
                     help="Earth curvature and refraction."),
        click.option("--refraction-coeff", "refraction_coeff", type=float, default=0.13,
                     show_default=True, help="Refraction coefficient k."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


@click.group("horizon")
def horizon():
    """Horizons (sky masks) from a DSM."""


@horizon.command("point")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.option("--x", "x", type=float, required=True, help="Observer x (DSM CRS).")
@click.option("--y", "y", type=float, required=True, help="Observer y (DSM CRS).")
@click.option("--z", "z", type=float, default=None,
              help="Absolute eye height (default DSM + --height).")
@_sweep_options
@click.option("--station-id", "station_id", default="", help="Station id stored in the outputs.")
@click.option("--glyph-scale", "scale_m", type=float, default=None,
              help="Sky-plot glyph radius, m (.gpkg/.geojson; default 10).")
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


@horizon.command("batch")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.argument("stations", type=click.Path(dir_okay=False))
@crs_opt
@_sweep_options
@click.option("--chunk-size", "chunk_size", type=int, default=None,
              help="Stations per chunk (one DSM window and one checkpoint each); default "
                   "automatic: 4 x max-distance tiles within a memory budget "
                   "(gisvis.batch.partition.auto_tiling).")
@click.option("--glyph-scale", "scale_m", type=float, default=None,
              help="Sky-plot glyph radius, m (default 10).")
@output_opt
@overwrite_opt
@resume_opt
@executor_options
@quiet_opt
@click.pass_context
def batch(ctx, dsm, stations, crs, observer_height_m, step_deg, max_distance_m, mode,
          edge_policy, north, curvature, refraction_coeff, chunk_size, scale_m, output,
          overwrite, resume, workers, scheduler, quiet):
    """Sky masks of every station of STATIONS (CSV or point file) into one .gpkg or .parquet.

    Without --workers/--scheduler the stations run in this process (numba
    threads); a rerun after an interruption resumes from OUTPUT.work/.
    """
    from gisvis.batch.executors import open_client
    from gisvis.batch._horizon_task import run_horizon_batch

    show = progress_enabled(ctx, quiet)
    with open_client(workers=workers, scheduler=scheduler) as client:
        echo_dashboard(client, show)
        summary = run_horizon_batch(dsm, stations, output, crs=crs,
                                    observer_height_m=observer_height_m, step_deg=step_deg,
                                    max_distance_m=max_distance_m, mode=mode,
                                    edge_policy=edge_policy, north=north, curvature=curvature,
                                    refraction_coeff=refraction_coeff, overwrite=overwrite,
                                    resume=resume, chunk_size=chunk_size, progress=show,
                                    scale_m=scale_m, client=client)
    if show:
        click.echo(f"{summary.output}: written; {summary.line()}")


@horizon.command("grid")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.option("--x", "x", type=float, required=True, help="Centre x (DSM CRS).")
@click.option("--y", "y", type=float, required=True, help="Centre y (DSM CRS).")
@click.option("--half-width", "half_width_m", type=float, default=30.0, show_default=True,
              help="Half the side of the candidate square, m.")
@click.option("--spacing", "spacing_m", type=float, default=1.0, show_default=True,
              help="Node spacing, m.")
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
