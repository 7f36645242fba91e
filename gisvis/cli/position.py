"""``gisvis position``: the two solutions, the accuracy report and the map layers of a session.

Layer 11 (faces): a thin wrapper over :func:`gisvis.pipelines.position.run_position`
(``gisvis position LOG`` or ``gisvis position session LOG``) and
:func:`gisvis.batch.positions.position_batch` (``gisvis position batch``).  Each
flag is the parameter's name with dashes (``--mask-deg``, ``--corr-min``,
``--observer-height-m``, ``--output-crs``...); the old ``--height``,
``--max-distance``, ``--uncertainty-radius`` and ``--crs`` still work and warn.
"""

from __future__ import annotations

import click

from gisvis.cli.options import (FLOAT_OR_NONE, DefaultCommandGroup, _apply, clk_opt,
                                echo_session_batch, initial_crs_opt, measurement_filter_options,
                                nav_opt, open_executor,
                                option, output_option, overwrite_opt, parse_initial,
                                parse_numbers, progress_enabled, quiet_opt,
                                session_batch_options, sp3_opt, sweep_options, truth_crs_opt,
                                wraps_api)


def _session_options(with_truth: bool):
    """Options shared by ``gisvis position LOG`` and ``gisvis position batch`` (API names).

    ``with_truth`` adds the per-session ``--truth`` and ``--station-id`` (a
    batch takes them from its sessions table).
    """
    opts = [
        nav_opt, sp3_opt, clk_opt,
        click.option("--dsm", "dsm", type=click.Path(dir_okay=False), default=None,
                     help="Surface model GeoTIFF: enables the sky mask and the 'selected' solution."),
        click.option("--initial", "initial", default="fix", show_default=True,
                     help="Initial position: 'fix' (phone Fix mean), 'wls' (WLS mean) or X,Y in "
                          "--initial-crs."),
        initial_crs_opt,
    ]
    if with_truth:
        opts.append(click.option("--truth", "truth", default=None,
                                 help="Truth point X,Y[,Z] in --truth-crs."))
    opts += [
        truth_crs_opt,
        option("--output-crs", "output_crs", old="--crs", default=None,
               help="CRS of the report and the map layers (default the DSM's, else the UTM zone)."),
        click.option("--mask-deg", "mask_deg", type=float, default=15.0, show_default=True,
                     help="Elevation mask of the signal classification (deg)."),
        click.option("--corr-min", "corr_min", type=float, default=0.4, show_default=True,
                     help="Mean Prc correlation that selects a candidate satellite."),
        sweep_options(mode="sector", edges=False, height_help="Phone height above the DSM surface, m."),
        click.option("--weights", "weights", type=click.Choice(["sigma", "cn0_el", "equal"]),
                     default=None,
                     help="WLS weights [default: sigma; cn0_el for a GSDC 2022/2023 table]."),
        click.option("--drift", "drift", type=click.Choice(["median", "velocity", "none"]),
                     default="median", show_default=True,
                     help="Clock-drift removal of the Prc series."),
        click.option("--clocks", "clocks", type=click.Choice(["constellation", "signal", "single"]),
                     default=None,
                     help="Receiver clock model of the WLS: one per constellation, per signal, "
                          "or one for all [default: constellation; single for a GSDC table, "
                          "whose IsrbMeters removed the inter-signal biases]."),
        click.option("--selected-clocks", "selected_clocks",
                     type=click.Choice(["held-isb", "constellation"]), default="held-isb",
                     show_default=True,
                     help="Clocks of the selected solution: inter-system biases held from the "
                          "all-satellite WLS, or one clock per constellation estimated again."),
        option("--uncertainty-radius-m", "uncertainty_radius_m", old="--uncertainty-radius",
               type=float, default=None,
               help="Label satellites with uncertainty-aware masks over this error radius (m) "
                    "around the initial position instead of the single mask (needs --dsm)."),
        click.option("--track-step-s", "track_step_s", type=FLOAT_OR_NONE, default=10.0,
                     show_default=True,
                     help="Thinning of the satellite tracks in the map layers, s; 'none' keeps "
                          "a point per epoch."),
        click.option("--wls-mask-deg", "wls_mask_deg", type=float, default=0.0, show_default=True,
                     help="Elevation mask of the all-satellite WLS (deg; 0: below the horizon "
                          "only, as Google's WLS)."),
        measurement_filter_options,
    ]
    if with_truth:
        opts.append(click.option("--station-id", "station_id", default=None,
                                 help="Station id of the outputs (default the log's name)."))
    return lambda f: _apply(f, opts)


@click.group("position", cls=DefaultCommandGroup, default_command="session")
def position():
    """Positioning of static phone sessions: WLS and the shadow-matching selection.

    \b
    gisvis position LOG --nav NAV --dsm DSM -o OUT.gpkg     one session (= position session)
    gisvis position batch SESSIONS --dsm DSM -o OUT_DIR     many sessions
    """


@wraps_api("gisvis.pipelines.position:run_position")
@position.command("session")
@click.argument("log", type=click.Path(dir_okay=False))
@_session_options(with_truth=True)
@output_option("Output GeoPackage (.gpkg); a WGS 84 .geojson and a .json summary go beside it.")
@overwrite_opt
@quiet_opt
@click.pass_context
def position_session(ctx, log, nav, sp3, clk, initial, truth, output, overwrite, quiet, **run_kw):
    """All-satellite WLS and shadow-matching solutions of the static session LOG.

    The default subcommand: 'gisvis position LOG ...' runs it.  Writes OUTPUT
    (.gpkg, layers in the output CRS), a WGS 84 .geojson copy and a .json
    summary beside it, all or nothing.
    """
    import warnings

    from gisvis.errors import GisvisWarning
    from gisvis.pipelines.position import run_position

    init = parse_initial(initial)
    tr = parse_numbers(truth, (2, 3), "--truth") if truth else None
    show = progress_enabled(ctx, quiet)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GisvisWarning)
        r = run_position(log, nav=list(nav) or None, sp3=list(sp3) or None, clk=list(clk) or None,
                         initial=init, truth=tr, output=output, overwrite=overwrite,
                         quiet=not show, **run_kw)
    if not show:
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
    if r.drop_report:
        from gisvis.gnss.filters import drop_line

        click.echo("  " + drop_line(r.drop_report, r.counts.get("wls_all_solved")))
    if s["rate_of_improvement_pct"] is not None:
        click.echo(f"  rate of improvement (Eq. 7): {s['rate_of_improvement_pct']:.0f}%")
    click.echo(f"written {', '.join(str(p) for p in r.outputs.values())}")


@wraps_api("gisvis.batch.positions:position_batch", "gisvis.pipelines.position:run_position")
@position.command("batch")
@click.argument("sessions", type=click.Path(exists=False))
@_session_options(with_truth=False)
@session_batch_options("Output folder: <session_id>.gpkg/.geojson/.json and "
                       "sessions_summary.csv/.gpkg.")
@click.pass_context
def batch(ctx, sessions, nav, sp3, clk, out_dir, on_error, summary_format, executor, resume,
          overwrite, quiet, **run_kw):
    """Position every session of SESSIONS into the folder OUTPUT.

    SESSIONS is a folder of session folders (each with gnss_log.txt[.gz] and
    optionally nav.rnx[.gz], truth.csv + session.json) or a CSV with a 'log'
    column and optionally session_id, nav, sp3, clk, dsm, initial,
    initial_crs, truth_x, truth_y, truth_z, truth_crs (see
    gisvis.batch.positions.read_sessions).  --nav/--dsm/--initial apply to
    sessions that name none.  Without --executor the sessions run in this
    process; a rerun after an interruption resumes from
    OUTPUT/sessions_summary.work/.  Exit status 1 when a session failed.
    """
    from gisvis.batch.positions import SUMMARY_NAME, position_batch

    show = progress_enabled(ctx, quiet)
    with open_executor(executor, show) as ex:
        summary, table = position_batch(
            sessions, out_dir, nav=list(nav) or None, sp3=list(sp3) or None, clk=list(clk) or None,
            executor=ex, resume=resume, overwrite=overwrite, progress=show, on_error=on_error,
            summary_format=summary_format, **run_kw)
    echo_session_batch(ctx, summary, table, show, f"{SUMMARY_NAME}.{summary_format}", on_error)
