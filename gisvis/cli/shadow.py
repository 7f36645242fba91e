"""``gisvis shadow-match``: grid shadow matching of a GnssLogger session.

Thin wrapper over :func:`gisvis.shadow.shadow_match`: ``read_android`` ->
``add_sv_states`` -> ``add_el_az`` -> ``shadow_match``; the score surface is
written as a GeoTIFF and the position printed.  Options map to the parameters
of the same meaning (``--half-width`` -> ``half_width_m``, ``--spacing`` ->
``spacing_m``, ``--mask`` -> ``mask_deg``, ``--cn0-mid`` -> ``cn0_mid_dbhz``,
``--cn0-scale`` -> ``cn0_scale_db``, ``--cn0-mid-slope`` -> ``cn0_mid_slope_db``,
``--flat-fallback/--no-flat-fallback``, ``--flat-share``, ``--flat-contrast`` -> the
flat-surface fallback's parameters of the same names).
"""

from __future__ import annotations

import click

from gisvis.cli.options import (DefaultCommandGroup, echo_dashboard, echo_session_batch, overwrite_opt,
                      progress_enabled, quiet_opt, session_batch_options, shadow_match_options)


@click.group("shadow-match", cls=DefaultCommandGroup, default_command="session")
def shadow_match():
    """Grid shadow matching of GnssLogger sessions against a DSM.

    \b
    gisvis shadow-match LOG --nav NAV --dsm DSM -o SCORE.tif     one session
        (options: gisvis shadow-match session --help)
    gisvis shadow-match batch SESSIONS --dsm DSM -o OUT_DIR      many sessions
    """


@shadow_match.command("session", hidden=True)
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--nav", "nav", required=True, multiple=True, type=click.Path(dir_okay=False),
              help="RINEX navigation file(s).")
@click.option("--dsm", "dsm", required=True, type=click.Path(dir_okay=False),
              help="Surface model GeoTIFF (its CRS is the map CRS).")
@click.option("--initial", "initial", default="fix", show_default=True,
              help="Initial position: 'fix' (the phone's Fix records), 'wls', or 'X,Y' in the "
                   "DSM CRS.")
@shadow_match_options
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Score surface GeoTIFF.")
@overwrite_opt
@quiet_opt
@click.pass_context
def shadow_match_session(ctx, log, nav, dsm, initial, half_width_m, spacing_m, mask_deg, cn0_mid_dbhz,
                 cn0_scale_db, cn0_mid_slope_db, estimator, per_epoch, flat_fallback, flat_share,
                 flat_contrast, output, overwrite, quiet):
    """Shadow-match the session in LOG against DSM; write the score surface to OUTPUT."""
    from gisvis.provenance import check_output
    from gisvis.shadow import shadow_match_log

    check_output(output, overwrite)
    show = progress_enabled(ctx, quiet)
    res, xy = shadow_match_log(log, list(nav), dsm, initial=initial, half_width_m=half_width_m,
                               spacing_m=spacing_m, mask_deg=mask_deg, cn0_mid_dbhz=cn0_mid_dbhz,
                               cn0_scale_db=cn0_scale_db, cn0_mid_slope_db=cn0_mid_slope_db,
                               estimator=estimator, per_epoch=per_epoch,
                               flat_fallback=flat_fallback, flat_share=flat_share,
                               flat_contrast=flat_contrast)
    res.write_geotiff(output, per_epoch=per_epoch, overwrite=overwrite)
    if show:
        click.echo(f"initial {xy[0]:.3f} {xy[1]:.3f}")
    click.echo(f"position {res.x:.3f} {res.y:.3f}  spread {res.spread_m:.2f} m  "
               f"best nodes {res.n_best}  candidates {res.params['n_candidates']}")
    if res.fallback:
        click.echo(f"fallback: {res.fallback_reason}")


@shadow_match.command("batch")
@click.argument("sessions", type=click.Path())
@click.option("--nav", "nav", multiple=True, type=click.Path(dir_okay=False),
              help="RINEX navigation file(s) of sessions that name none.")
@click.option("--dsm", "dsm", type=click.Path(dir_okay=False), default=None,
              help="Surface model GeoTIFF of sessions that name none.")
@click.option("--initial", "initial", default="fix", show_default=True,
              help="Initial position of sessions that give none: 'fix', 'wls' or 'X,Y' (DSM CRS).")
@shadow_match_options
@session_batch_options("Output folder: <session_id>.tif/.json and shadow_summary.csv/.gpkg.")
@click.pass_context
def batch(ctx, sessions, nav, dsm, initial, half_width_m, spacing_m, mask_deg, cn0_mid_dbhz,
          cn0_scale_db, cn0_mid_slope_db, estimator, per_epoch, flat_fallback, flat_share,
          flat_contrast, out_dir, errors, summary_format,
          workers, scheduler, resume, overwrite, quiet):
    """Shadow-match every session of SESSIONS into the folder OUTPUT.

    SESSIONS is a folder of session folders or a sessions CSV (as for
    'gisvis position batch').  Each session gives OUTPUT/<session_id>.tif
    (score surface) and .json (position); shadow_summary.csv/.gpkg list them
    all.  A rerun after an interruption resumes from
    OUTPUT/shadow_summary.work/.  Exit status 1 when a session failed.
    """
    from gisvis.batch.executors import open_client
    from gisvis.batch.shadow_matches import run_shadow_batch

    show = progress_enabled(ctx, quiet)
    with open_client(workers=workers, scheduler=scheduler) as client:
        echo_dashboard(client, show)
        summary, table = run_shadow_batch(
            sessions, out_dir, nav=list(nav) or None, dsm=dsm, initial=initial,
            half_width_m=half_width_m, spacing_m=spacing_m, mask_deg=mask_deg,
            cn0_mid_dbhz=cn0_mid_dbhz, cn0_scale_db=cn0_scale_db,
            cn0_mid_slope_db=cn0_mid_slope_db, estimator=estimator, per_epoch=per_epoch,
            flat_fallback=flat_fallback, flat_share=flat_share, flat_contrast=flat_contrast,
            client=client, resume=resume, overwrite=overwrite, progress=show, errors=errors,
            summary_format=summary_format)
    echo_session_batch(ctx, summary, table, show, f".{summary_format}")
