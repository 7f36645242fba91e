"""``gisvis horizon``: sky masks of one point, of a station table, of a candidate grid.

Layer 11 (faces): thin click wrappers over :func:`gisvis.horizon.compute_horizon`,
:func:`gisvis.batch.horizons.horizon_batch`, :func:`gisvis.skymask.read_skymask`
(``horizon query``) and :func:`gisvis.horizon.horizon_grid`;
each flag is the parameter's name with dashes (``--observer-height-m``,
``--step-deg``, ``--max-distance-m``, ``--half-width-m``, ``--spacing-m``;
the old ``--height``, ``--step``, ``--max-distance``, ``--half-width``,
``--spacing``, ``--glyph-scale`` still work and warn).
"""

from __future__ import annotations

from pathlib import Path

import click

from gisvis.cli.options import (candidate_grid_options, crs_opt, executor_options,
                                on_error_opt, open_executor, option, output_opt,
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
@click.option("--layers", "layers", default=None, metavar="LIST",
              help="Layers besides the compact footprint layer (always written): a comma-"
                   "separated list of glyph, skyline, barrier, or 'all'.")
@on_error_opt
@output_opt
@overwrite_opt
@resume_opt
@executor_options
@quiet_opt
@click.pass_context
def batch(ctx, dsm, stations, crs, observer_height_m, step_deg, max_distance_m, mode,
          edge_policy, north, curvature, refraction_coeff, chunk_size, block_size_m, memory_mb,
          scale_m, layers, on_error, output, overwrite, resume, executor, quiet):
    """Sky masks of every station of STATIONS (CSV or point file) into one .gpkg or .parquet.

    By default one compact feature per station (footprint, sky view factor,
    elevation profile); --layers adds the glyph, skyline and barrier-point
    layers.  Without --executor the stations run in this process (numba
    threads); a rerun after an interruption resumes from OUTPUT.work/.
    """
    from gisvis.batch.horizons import horizon_batch

    show = progress_enabled(ctx, quiet)
    with open_executor(executor, show) as ex:
        summary = horizon_batch(dsm, stations, output, crs=crs,
                                observer_height_m=observer_height_m, step_deg=step_deg,
                                max_distance_m=max_distance_m, mode=mode,
                                edge_policy=edge_policy, north=north, curvature=curvature,
                                refraction_coeff=refraction_coeff, layers=layers,
                                on_error=on_error, overwrite=overwrite,
                                resume=resume, chunk_size=chunk_size, block_size_m=block_size_m,
                                memory_mb=memory_mb, progress=show, scale_m=scale_m,
                                executor=ex)
    failed = summary.failures
    if show:
        for r in failed.itertuples():
            click.echo(f"failed {r.item_id}: {r.error_type}: {r.message}", err=True)
        click.echo(f"{summary.output}: written; {summary.line()}, {len(failed)} failed")
    if len(failed):
        click.echo(f"Warning: {len(failed)} of {summary.n_items} station(s) failed and were "
                   f"skipped (the failures table of {summary.output})", err=True)


@wraps_api("gisvis.skymask.readers:read_skymask")
@horizon.command("query")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--station-id", "--station", "station_id", default=None,
              help="The station to print (required when the file holds several).")
@click.option("--layer-prefix", "layer_prefix", default="", show_default=True,
              help="Layer name prefix of a GeoPackage written with one.")
def query(path, station_id, layer_prefix):
    """Print one station's sky mask from PATH (a batch output, .gpkg/.parquet/.csv) as CSV.

    The header lines (starting with #) give the station, observer, sky view
    factor and parameters; then one row per azimuth: az_deg, el_deg, dist_m,
    x_m, y_m, z_m, edge.
    """
    import json

    from gisvis.skymask import read_skymask

    m = read_skymask(path, station_id, layer_prefix=layer_prefix)
    x, y, z = m.observer
    click.echo(f"# station {m.station_id}; observer {x:.3f} {y:.3f} {z:.3f} "
               f"({m.crs.to_string() if m.crs is not None else 'no CRS'}); "
               f"sky view factor {m.sky_view_factor():.4f}; {m.n} azimuths")
    click.echo(f"# params {json.dumps(m.params, sort_keys=True)}")
    click.echo(m.to_frame().to_csv(index=False, lineterminator="\n"), nl=False)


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
