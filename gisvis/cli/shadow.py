"""``gisvis shadow-match``: grid shadow matching of GnssLogger sessions.

Layer 11 (faces): a thin wrapper over :func:`gisvis.pipelines.shadow.shadow_match_log`
(``read_android`` -> ``add_sv_states`` -> ``add_el_az`` ->
:func:`gisvis.shadow.shadow_match`; the score surface is written as a GeoTIFF
and the position printed) and :func:`gisvis.batch.shadow_matches.shadow_batch`.
Each flag is the parameter's name with dashes (``--half-width-m``,
``--spacing-m``, ``--mask-deg``, ``--cn0-mid-dbhz``...,
:func:`gisvis.cli.options.shadow_match_options`); the old ``--half-width``,
``--spacing``, ``--mask``, ``--cn0-mid``, ``--cn0-scale`` and ``--cn0-mid-slope``
still work and warn.
"""

from __future__ import annotations

import click

from gisvis.cli.options import (DefaultCommandGroup, echo_session_batch, initial_crs_opt,
                                measurement_filter_options, open_executor, output_option, overwrite_opt, parse_initial,
                                progress_enabled, quiet_opt, session_batch_options,
                                shadow_match_options, truth_crs_opt, wraps_api)


@click.group("shadow-match", cls=DefaultCommandGroup, default_command="session")
def shadow_match():
    """Grid shadow matching of GnssLogger sessions against a DSM.

    \b
    gisvis shadow-match LOG --nav NAV --dsm DSM -o SCORE.tif     one session (= session)
    gisvis shadow-match batch SESSIONS --dsm DSM -o OUT_DIR      many sessions
    """


@wraps_api("gisvis.pipelines.shadow:shadow_match_log", "gisvis.shadow.match:shadow_match",
           "gisvis.shadow.match:ShadowMatchResult.write_geotiff")
@shadow_match.command("session")
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--nav", "nav", required=True, multiple=True, type=click.Path(dir_okay=False),
              help="RINEX navigation file(s).")
@click.option("--dsm", "dsm", required=True, type=click.Path(dir_okay=False),
              help="Surface model GeoTIFF (its CRS is the map CRS).")
@click.option("--initial", "initial", default="fix", show_default=True,
              help="Initial position: 'fix' (the phone's Fix records), 'wls', or 'X,Y' in "
                   "--initial-crs.")
@initial_crs_opt
@shadow_match_options
@measurement_filter_options
@output_option("Score surface GeoTIFF.")
@overwrite_opt
@quiet_opt
@click.pass_context
def shadow_match_session(ctx, log, nav, dsm, initial, initial_crs, output, overwrite, quiet,
                         **shadow_kw):
    """Shadow-match the session in LOG against DSM; write the score surface to OUTPUT.

    The default subcommand: 'gisvis shadow-match LOG ...' runs it.  The
    position line is the result and prints even with --quiet.
    """
    from gisvis.provenance import check_output
    from gisvis.pipelines.shadow import shadow_match_log

    import warnings

    from gisvis.errors import GisvisWarning
    from gisvis.gnss.filters import drop_line

    check_output(output, overwrite)
    show = progress_enabled(ctx, quiet)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GisvisWarning)
        res, xy = shadow_match_log(log, list(nav), dsm, initial=parse_initial(initial),
                                   initial_crs=initial_crs,
                                   **shadow_kw)
    if show:
        for w in caught:
            if issubclass(w.category, GisvisWarning):
                click.echo(f"Warning: {w.message}", err=True)
        click.echo(drop_line(res.drop_report))
    res.write_geotiff(output, per_epoch=shadow_kw["per_epoch"], overwrite=overwrite)
    if show:
        click.echo(f"initial {xy[0]:.3f} {xy[1]:.3f}")
    click.echo(f"position {res.x:.3f} {res.y:.3f}  spread {res.spread_m:.2f} m  "
               f"best nodes {res.n_best}  candidates {res.params['n_candidates']}")
    if res.fallback:
        click.echo(f"fallback: {res.fallback_reason}")


@wraps_api("gisvis.batch.shadow_matches:shadow_batch", "gisvis.pipelines.shadow:shadow_match_log",
           "gisvis.shadow.match:shadow_match")
@shadow_match.command("batch")
@click.argument("sessions", type=click.Path())
@click.option("--nav", "nav", multiple=True, type=click.Path(dir_okay=False),
              help="RINEX navigation file(s) of sessions that name none.")
@click.option("--dsm", "dsm", type=click.Path(dir_okay=False), default=None,
              help="Surface model GeoTIFF of sessions that name none.")
@click.option("--initial", "initial", default="fix", show_default=True,
              help="Initial position of sessions that give none: 'fix', 'wls' or 'X,Y' in "
                   "--initial-crs.")
@initial_crs_opt
@truth_crs_opt
@shadow_match_options
@measurement_filter_options
@session_batch_options("Output folder: <session_id>.tif/.json and shadow_summary.csv/.gpkg.")
@click.pass_context
def batch(ctx, sessions, nav, dsm, initial, out_dir, on_error, summary_format, executor, resume,
          overwrite, quiet, **shadow_kw):
    """Shadow-match every session of SESSIONS into the folder OUTPUT.

    SESSIONS is a folder of session folders or a sessions CSV (as for
    'gisvis position batch').  Each session gives OUTPUT/<session_id>.tif
    (score surface) and .json (position); shadow_summary.csv/.gpkg list them
    all.  A rerun after an interruption resumes from
    OUTPUT/shadow_summary.work/.  Exit status 1 when a session failed.
    """
    from gisvis.batch.shadow_matches import shadow_batch

    show = progress_enabled(ctx, quiet)
    with open_executor(executor, show) as ex:
        summary, table = shadow_batch(
            sessions, out_dir, nav=list(nav) or None, dsm=dsm, initial=initial,
            executor=ex, resume=resume, overwrite=overwrite, progress=show, on_error=on_error,
            summary_format=summary_format, **shadow_kw)
    echo_session_batch(ctx, summary, table, show, f".{summary_format}", on_error)
