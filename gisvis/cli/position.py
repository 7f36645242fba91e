"""``gisvis position``: the two solutions, the accuracy report and the map layers of a session.

A thin wrapper over :func:`gisvis.pipelines.position.run_position`; options carry
its parameter names (``--mask-deg`` -> ``mask_deg``, ``--corr-min`` ->
``corr_min``, ``--height`` -> ``observer_height_m``...).
"""

from __future__ import annotations

import click

from gisvis.cli.options import (DefaultCommandGroup, echo_dashboard, echo_session_batch, output_opt,
                      overwrite_opt, progress_enabled, quiet_opt, session_batch_options)


def _numbers(text, n, what):
    from gisvis.errors import ParameterError

    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) not in n:
        raise ParameterError(f"{what} must be {' or '.join('X,Y' if k == 2 else 'X,Y,Z' for k in n)}, "
                             f"got {text!r}")
    return v


def _initial(text):
    t = text.strip().lower()
    if t in ("fix", "wls"):
        return t
    return _numbers(text, (2,), "--initial ('fix', 'wls' or X,Y)")


def _session_options(with_truth: bool):
    """Options shared by ``gisvis position LOG`` and ``gisvis position batch`` (API names)."""
    return lambda f: _add_session_options(f, with_truth)


def _add_session_options(f, with_truth):
    opts = [
        click.option("--nav", "nav", multiple=True, type=click.Path(dir_okay=False),
                     help="Broadcast navigation file (RINEX 2/3); repeat for several."),
        click.option("--sp3", "sp3", multiple=True, type=click.Path(dir_okay=False),
                     help="Precise orbits (SP3)."),
        click.option("--clk", "clk", multiple=True, type=click.Path(dir_okay=False),
                     help="Precise clocks, with --sp3."),
        click.option("--dsm", "dsm", type=click.Path(dir_okay=False), default=None,
                     help="Surface model GeoTIFF: enables the sky mask and the 'selected' solution."),
        click.option("--initial", "initial", default="fix", show_default=True,
                     help="Initial position: 'fix' (phone Fix mean), 'wls' (WLS mean) or X,Y in "
                          "--initial-crs."),
        click.option("--initial-crs", "initial_crs", default=None,
                     help="CRS of --initial X,Y (default the DSM's)."),
    ]
    tail = [
        click.option("--crs", "crs", default=None,
                     help="Report CRS (default the DSM's, else the UTM zone)."),
        click.option("--mask-deg", "mask_deg", type=float, default=15.0, show_default=True,
                     help="Elevation mask of the signal classification (deg)."),
        click.option("--corr-min", "corr_min", type=float, default=0.4, show_default=True,
                     help="Mean Prc correlation that selects a candidate satellite."),
        click.option("--height", "observer_height_m", type=float, default=1.5, show_default=True,
                     help="Phone height above the DSM surface (m)."),
        click.option("--step-deg", "step_deg", type=float, default=1.0, show_default=True,
                     help="Sky-mask azimuth step."),
        click.option("--max-distance", "max_distance_m", type=float, default=300.0,
                     show_default=True, help="Sky-mask range (m)."),
        click.option("--mode", "mode", type=click.Choice(["ray", "sector"]), default="sector",
                     show_default=True, help="Sky-mask sweep."),
        click.option("--weights", "weights", type=click.Choice(["sigma", "cn0_el", "equal"]),
                     default="sigma", show_default=True, help="WLS weights."),
        click.option("--drift", "drift", type=click.Choice(["median", "velocity", "none"]),
                     default="median", show_default=True,
                     help="Clock-drift removal of the Prc series."),
        click.option("--uncertainty-radius", "uncertainty_radius_m", type=float, default=None,
                     help="Label satellites with uncertainty-aware masks over this error radius "
                          "(m) around the initial position instead of the single mask (needs --dsm)."),
    ]
    truth = [click.option("--truth-crs", "truth_crs", default=None,
                          help="CRS of the truth (default the DSM's).")]
    if with_truth:
        truth.insert(0, click.option("--truth", "truth", default=None,
                                     help="Truth point X,Y[,Z] in --truth-crs."))
    for o in reversed(opts + truth + tail):
        f = o(f)
    return f


@click.group("position", cls=DefaultCommandGroup, default_command="session",
             context_settings={"help_option_names": ["-h", "--help"]})
def position():
    """Positioning of static phone sessions: WLS and the shadow-matching selection.

    \b
    gisvis position LOG --nav NAV --dsm DSM -o OUT.gpkg     one session
        (options: gisvis position session --help)
    gisvis position batch SESSIONS --dsm DSM -o OUT_DIR     many sessions
    """


@position.command("session", hidden=True)
@click.argument("log", type=click.Path(dir_okay=False))
@_session_options(with_truth=True)
@output_opt
@overwrite_opt
@quiet_opt
@click.pass_context
def position_session(ctx, log, nav, sp3, clk, dsm, initial, initial_crs, truth, truth_crs, crs, mask_deg, corr_min,
             observer_height_m, step_deg, max_distance_m, mode, weights, drift, uncertainty_radius_m, output,
             overwrite, quiet):
    """All-satellite WLS and shadow-matching solutions of the static session LOG.

    Writes OUTPUT (.gpkg, layers in the DSM's CRS), a WGS 84 .geojson copy and a
    .json summary beside it, all or nothing.
    """
    import warnings

    from gisvis.errors import GisvisWarning
    from gisvis.pipelines.position import run_position

    init = _initial(initial)
    tr = _numbers(truth, (2, 3), "--truth") if truth else None
    show = progress_enabled(ctx, quiet)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GisvisWarning)
        r = run_position(log, nav=list(nav) or None, sp3=list(sp3) or None, clk=list(clk) or None, dsm=dsm,
                         initial=init, initial_crs=initial_crs, truth=tr, truth_crs=truth_crs, crs=crs,
                         mask_deg=mask_deg, corr_min=corr_min, observer_height_m=observer_height_m,
                         step_deg=step_deg, max_distance_m=max_distance_m, mode=mode, weights=weights,
                         drift=drift, uncertainty_radius_m=uncertainty_radius_m, output=output,
                         overwrite=overwrite, quiet=not show)
    if quiet:
        return
    for w in caught:
        if issubclass(w.category, GisvisWarning):
            click.echo(f"Warning: {w.message}", err=True)
    s = r.summary()
    c = s["classification"]
    click.echo(f"{s['station_id']}: {r.counts['n_epochs']} epochs, initial {r.initial['source']}; "
               f"{c['n_signal_visible']}/{c['n_observed']} satellites signal-visible"
               + (f", {c['n_selected']} selected ({c['n_common']} common)" if c["n_selected"] is not None else ""))
    for name in ("wls_all", "selected"):
        v = s["solutions"][name]
        if v is None:
            continue
        line = f"  {name:8s} x {v['mean_x_m']:.3f}  y {v['mean_y_m']:.3f}  ({v['n_epochs']} epochs)"
        if "dd_m" in v and v["dd_m"] is not None:
            line += f"  dX {v['dx_m']:+.3f}  dY {v['dy_m']:+.3f}  dD {v['dd_m']:.3f} m"
        click.echo(line)
    if s["rate_of_improvement_pct"] is not None:
        click.echo(f"  rate of improvement (Eq. 7): {s['rate_of_improvement_pct']:.0f}%")
    click.echo(f"written {', '.join(str(p) for p in r.outputs.values())}")


@position.command("batch")
@click.argument("sessions", type=click.Path(exists=False))
@_session_options(with_truth=False)
@session_batch_options("Output folder: <session_id>.gpkg/.geojson/.json and "
                       "sessions_summary.csv/.gpkg.")
@click.pass_context
def batch(ctx, sessions, nav, sp3, clk, dsm, initial, initial_crs, truth_crs, crs, mask_deg, corr_min,
          observer_height_m, step_deg, max_distance_m, mode, weights, drift, uncertainty_radius_m, out_dir,
          errors,
          summary_format, workers, scheduler, resume, overwrite, quiet):
    """Position every session of SESSIONS into the folder OUTPUT.

    SESSIONS is a folder of session folders (each with gnss_log.txt[.gz] and
    optionally nav.rnx[.gz], truth.csv + session.json) or a CSV with a 'log'
    column and optionally session_id, nav, sp3, clk, dsm, initial,
    initial_crs, truth_x, truth_y, truth_z, truth_crs (see
    gisvis.batch.positions.read_sessions).  --nav/--dsm/--initial apply to
    sessions that name none.  Without --workers/--scheduler the sessions run
    in this process; a rerun after an interruption resumes from
    OUTPUT/sessions_summary.work/.  Exit status 1 when a session failed.
    """
    from gisvis.batch.executors import open_client
    from gisvis.batch.positions import SUMMARY_NAME, run_position_batch

    show = progress_enabled(ctx, quiet)
    with open_client(workers=workers, scheduler=scheduler) as client:
        echo_dashboard(client, show)
        summary, table = run_position_batch(
            sessions, out_dir, nav=list(nav) or None, sp3=list(sp3) or None, clk=list(clk) or None,
            dsm=dsm, initial=initial, initial_crs=initial_crs, truth_crs=truth_crs, crs=crs,
            mask_deg=mask_deg, corr_min=corr_min, observer_height_m=observer_height_m,
            step_deg=step_deg, max_distance_m=max_distance_m, mode=mode, weights=weights, drift=drift,
            uncertainty_radius_m=uncertainty_radius_m, client=client, resume=resume, overwrite=overwrite, progress=show, errors=errors,
            summary_format=summary_format)
    echo_session_batch(ctx, summary, table, show, f"{SUMMARY_NAME}.{summary_format}")
