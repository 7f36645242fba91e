"""``gisvis shadow-match``: grid shadow matching of a GnssLogger session.

Thin wrapper over :func:`gisvis.shadow.shadow_match`: ``read_android`` ->
``add_sv_states`` -> ``add_el_az`` -> ``shadow_match``; the score surface is
written as a GeoTIFF and the position printed.  Options map to the parameters
of the same meaning (``--half-width`` -> ``half_width_m``, ``--spacing`` ->
``spacing_m``, ``--mask`` -> ``mask_deg``, ``--cn0-mid`` -> ``cn0_mid_dbhz``,
``--cn0-scale`` -> ``cn0_scale_db``, ``--cn0-mid-slope`` -> ``cn0_mid_slope_db``).
"""

from __future__ import annotations

import click

from .options import (DefaultCommandGroup, echo_dashboard, executor_options, overwrite_opt,
                      progress_enabled, quiet_opt, resume_opt)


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
@click.option("--half-width", "half_width_m", type=float, default=30.0, show_default=True,
              help="Candidate grid half width, m.")
@click.option("--spacing", "spacing_m", type=float, default=1.0, show_default=True,
              help="Candidate spacing, m (a multiple of the DSM cell size).")
@click.option("--mask", "mask_deg", type=float, default=15.0, show_default=True,
              help="Elevation mask, degrees.")
@click.option("--cn0-mid", "cn0_mid_dbhz", type=float, default=35.0, show_default=True,
              help="C/N0 of LOS probability 0.5, dB-Hz.")
@click.option("--cn0-scale", "cn0_scale_db", type=float, default=3.0, show_default=True,
              help="Logistic scale of the C/N0 -> LOS probability, dB.")
@click.option("--cn0-mid-slope", "cn0_mid_slope_db", type=float, default=0.0, show_default=True,
              help="Elevation dependence of the middle: + slope * (sin(el) - 0.5), dB.")
@click.option("--estimator", type=click.Choice(["max-mean", "weighted"]), default="max-mean",
              show_default=True, help="Mean of the max-score nodes, or softmax-weighted mean.")
@click.option("--per-epoch", "per_epoch", is_flag=True, default=False,
              help="Write one band per epoch instead of the session score.")
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Score surface GeoTIFF.")
@overwrite_opt
@quiet_opt
@click.pass_context
def shadow_match_session(ctx, log, nav, dsm, initial, half_width_m, spacing_m, mask_deg, cn0_mid_dbhz,
                 cn0_scale_db, cn0_mid_slope_db, estimator, per_epoch, output, overwrite, quiet):
    """Shadow-match the session in LOG against DSM; write the score surface to OUTPUT."""
    from ..provenance import check_output
    from ..shadow import shadow_match_log

    check_output(output, overwrite)
    show = progress_enabled(ctx, quiet)
    res, xy = shadow_match_log(log, list(nav), dsm, initial=initial, half_width_m=half_width_m,
                               spacing_m=spacing_m, mask_deg=mask_deg, cn0_mid_dbhz=cn0_mid_dbhz,
                               cn0_scale_db=cn0_scale_db, cn0_mid_slope_db=cn0_mid_slope_db,
                               estimator=estimator, per_epoch=per_epoch)
    res.write_geotiff(output, per_epoch=per_epoch, overwrite=overwrite)
    if show:
        click.echo(f"initial {xy[0]:.3f} {xy[1]:.3f}")
    click.echo(f"position {res.x:.3f} {res.y:.3f}  spread {res.spread_m:.2f} m  "
               f"best nodes {res.n_best}  candidates {res.params['n_candidates']}")


@shadow_match.command("batch")
@click.argument("sessions", type=click.Path())
@click.option("--nav", "nav", multiple=True, type=click.Path(dir_okay=False),
              help="RINEX navigation file(s) of sessions that name none.")
@click.option("--dsm", "dsm", type=click.Path(dir_okay=False), default=None,
              help="Surface model GeoTIFF of sessions that name none.")
@click.option("--initial", "initial", default="fix", show_default=True,
              help="Initial position of sessions that give none: 'fix', 'wls' or 'X,Y' (DSM CRS).")
@click.option("--half-width", "half_width_m", type=float, default=30.0, show_default=True,
              help="Candidate grid half width, m.")
@click.option("--spacing", "spacing_m", type=float, default=1.0, show_default=True,
              help="Candidate spacing, m (a multiple of the DSM cell size).")
@click.option("--mask", "mask_deg", type=float, default=15.0, show_default=True,
              help="Elevation mask, degrees.")
@click.option("--cn0-mid", "cn0_mid_dbhz", type=float, default=35.0, show_default=True,
              help="C/N0 of LOS probability 0.5, dB-Hz.")
@click.option("--cn0-scale", "cn0_scale_db", type=float, default=3.0, show_default=True,
              help="Logistic scale of the C/N0 -> LOS probability, dB.")
@click.option("--cn0-mid-slope", "cn0_mid_slope_db", type=float, default=0.0, show_default=True,
              help="Elevation dependence of the middle: + slope * (sin(el) - 0.5), dB.")
@click.option("--estimator", type=click.Choice(["max-mean", "weighted"]), default="max-mean",
              show_default=True, help="Mean of the max-score nodes, or softmax-weighted mean.")
@click.option("--per-epoch", "per_epoch", is_flag=True, default=False,
              help="Write one band per epoch instead of the session score.")
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder: <session_id>.tif/.json and shadow_summary.csv/.gpkg.")
@click.option("--errors", "errors", type=click.Choice(["continue", "raise"]), default="continue",
              show_default=True, help="Go on after a failing session, or stop at the first.")
@executor_options
@resume_opt
@overwrite_opt
@quiet_opt
@click.pass_context
def batch(ctx, sessions, nav, dsm, initial, half_width_m, spacing_m, mask_deg, cn0_mid_dbhz,
          cn0_scale_db, cn0_mid_slope_db, estimator, per_epoch, out_dir, errors, workers,
          scheduler, resume, overwrite, quiet):
    """Shadow-match every session of SESSIONS into the folder OUTPUT.

    SESSIONS is a folder of session folders or a sessions CSV (as for
    'gisvis position batch').  Each session gives OUTPUT/<session_id>.tif
    (score surface) and .json (position); shadow_summary.csv/.gpkg list them
    all.  A rerun after an interruption resumes from
    OUTPUT/shadow_summary.work/.  Exit status 1 when a session failed.
    """
    from ..scale.executors import open_client
    from ..scale.shadow import run_shadow_batch

    show = progress_enabled(ctx, quiet)
    with open_client(workers=workers, scheduler=scheduler) as client:
        echo_dashboard(client, show)
        summary, table = run_shadow_batch(
            sessions, out_dir, nav=list(nav) or None, dsm=dsm, initial=initial,
            half_width_m=half_width_m, spacing_m=spacing_m, mask_deg=mask_deg,
            cn0_mid_dbhz=cn0_mid_dbhz, cn0_scale_db=cn0_scale_db,
            cn0_mid_slope_db=cn0_mid_slope_db, estimator=estimator, per_epoch=per_epoch,
            client=client, resume=resume, overwrite=overwrite, progress=show, errors=errors)
    failed = table[table["status"] == "failed"]
    if show:
        for r in table.itertuples():
            if r.warnings:
                click.echo(f"Warning: {r.session_id}: {r.warnings}", err=True)
        for r in failed.itertuples():
            click.echo(f"failed {r.session_id}: {r.error}", err=True)
        click.echo(f"{summary.output} (+ .gpkg): written; {summary.line('sessions')}, "
                   f"{len(failed)} failed")
    if len(failed):
        click.echo(f"Error: {len(failed)} of {len(table)} session(s) failed (see {summary.output}); "
                   "rerun the same command to retry them", err=True)
        ctx.exit(1)
