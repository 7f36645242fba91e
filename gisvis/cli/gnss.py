"""``gisvis gnss``: observables from a phone log, sky-mask visibility prediction.

Layer 11 (faces): thin wrappers over
:func:`gisvis.gnss.observables.compute_observables` /
:func:`~gisvis.gnss.observables.write_observables` and
:func:`gisvis.method.predict.predict_visibility` /
:func:`~gisvis.method.predict.write_visibility`; each flag is the parameter's
name with dashes (``--keep-invalid``, ``--min-fraction``, ``--summary-path``;
the old ``--summary`` still works and warns).
"""

from __future__ import annotations

from pathlib import Path

import click

from gisvis.cli.options import (clk_opt, measurement_filter_options, nav_opt, option, output_opt,
                                overwrite_opt, parse_numbers, progress_enabled, quiet_opt, sp3_opt,
                                wraps_api)


@click.group("gnss")
def gnss():
    """Smartphone GNSS: observables and sky-mask visibility."""


def _parse_receiver(text):
    """``--receiver``: ``"auto"``, ``"none"`` (None) or an ECEF point from ``"X,Y,Z"``."""
    t = text.strip().lower()
    if t == "auto":
        return "auto"
    if t == "none":
        return None
    return parse_numbers(text, (3,), "--receiver ('auto', 'none' or ECEF metres X,Y,Z)")


@wraps_api("gisvis.gnss.observables:compute_observables",
           "gisvis.gnss.observables:write_observables")
@gnss.command("observables")
@click.argument("log", type=click.Path(dir_okay=False))
@nav_opt
@sp3_opt
@clk_opt
@click.option("--receiver", "receiver", default="auto", show_default=True,
              help="Receiver ECEF 'X,Y,Z' in metres, 'auto' (Fix mean, else WLS) or 'none'.")
@click.option("--keep-invalid", "keep_invalid", is_flag=True, default=False,
              help="Keep rows rejected by the measurement checks (valid / reject_reason columns).")
@measurement_filter_options
@output_opt
@overwrite_opt
@quiet_opt
@click.pass_context
def observables(ctx, log, nav, sp3, clk, receiver, keep_invalid, output, overwrite, quiet,
                **filters):
    """Satellite states, clock, iono/tropo and el/az for every measurement of LOG.

    LOG is a GnssLogger raw log or a RINEX 3 observation file; OUTPUT is .csv
    (with a .json provenance sidecar) or .parquet.
    """
    from gisvis.errors import ParameterError
    from gisvis.gnss.observables import compute_observables, write_observables
    from gisvis.provenance import check_output

    ext = Path(output).suffix.lower()
    if ext not in (".csv", ".parquet"):
        raise ParameterError(f"{output}: output must end in .csv or .parquet")
    check_output(output, overwrite)
    if ext == ".csv":
        check_output(output + ".json", overwrite)
    obs = compute_observables(log, nav=list(nav) or None, sp3=list(sp3) or None, clk=list(clk) or None,
                              receiver=_parse_receiver(receiver), keep_invalid=keep_invalid,
                              **filters)
    write_observables(obs, output, overwrite=overwrite)
    if progress_enabled(ctx, quiet):
        from gisvis.gnss.filters import drop_warnings

        for msg in drop_warnings(obs.drop_report):
            click.echo(f"Warning: {msg}", err=True)
        _print_reports(obs, output)


def _print_reports(obs, output):
    from gisvis.gnss.filters import drop_line

    rep = obs.filter_report
    rejected = rep[rep["count"] > 0]
    n_rej = int(rep["count"].sum())
    click.echo(f"{obs.source}: {len(obs.table)} rows written to {output}")
    if obs.drop_report:
        click.echo(drop_line(obs.drop_report))
    click.echo(f"filter report: {n_rej} rows rejected" + (":" if n_rej else ""))
    for r in rejected.itertuples():
        click.echo(f"  {r.count:8d}  {r.reason}")
    s = obs.ephemeris_summary()
    click.echo(f"ephemeris: {s['n_rows'] - s['n_rows_missing']}/{s['n_rows']} rows, "
               f"{s['n_sv'] - s['n_sv_missing']}/{s['n_sv']} satellites with a valid ephemeris; "
               f"{s['n_epochs_missing']} of {s['n_epochs']} epochs without any")
    miss = obs.ephemeris_report[obs.ephemeris_report["n_rows_missing"] > 0]
    for reason, g in miss.groupby("reason", sort=False):
        click.echo(f"  {reason}: {', '.join(g['sv'].astype(str))}")
    if obs.receiver_ecef is not None:
        x, y, z = obs.receiver_ecef
        click.echo(f"receiver ECEF {x:.2f}, {y:.2f}, {z:.2f} m ({obs.receiver_source})")
    else:
        click.echo("receiver: none (no el/az, iono, tropo)")


@wraps_api("gisvis.method.predict:predict_visibility", "gisvis.method.predict:write_visibility",
           "gisvis.skymask.readers:read_skymask")
@gnss.command("predict")
@click.argument("obs_table", metavar="OBS", type=click.Path(dir_okay=False))
@click.option("--skymask", "skymask", required=True, type=click.Path(dir_okay=False),
              help="Sky mask .gpkg or .csv (gisvis horizon output).")
@click.option("--station-id", "station_id", default=None, help="Station of a multi-station GeoPackage.")
@click.option("--layer-prefix", "layer_prefix", default="", show_default=True,
              help="Layer name prefix of a GeoPackage written with one.")
@click.option("--interp", "interp", type=click.Choice(["linear", "nearest", "max"]), default="linear",
              show_default=True, help="Mask interpolation between azimuth samples.")
@click.option("--rule", "rule", type=click.Choice(["majority", "mean"]), default="majority",
              show_default=True, help="Per-satellite class: majority of epochs or mean margin.")
@click.option("--min-fraction", "min_fraction", type=float, default=0.5, show_default=True,
              help="--rule majority: fraction of epochs that must be visible.")
@click.option("--correct-north/--no-correct-north", "correct_north", default=True,
              show_default=True,
              help="Turn the true-north satellite azimuths into grid azimuths for a grid-north "
                   "mask (meridian convergence).")
@option("--summary-path", "summary_path", old="--summary", type=click.Path(dir_okay=False),
        default=None, help="Per-satellite summary CSV (default OUTPUT stem + '_sv.csv').")
@output_opt
@overwrite_opt
@quiet_opt
@click.pass_context
def predict(ctx, obs_table, skymask, station_id, layer_prefix, interp, rule, min_fraction,
            correct_north, summary_path, output, overwrite, quiet):
    """Per-epoch and per-satellite visibility predicted by a sky mask.

    OBS is a table written by 'gisvis gnss observables' (.csv or .parquet).
    """
    from gisvis.gnss.observables import read_observables
    from gisvis.method.predict import predict_visibility, write_visibility
    from gisvis.skymask import read_skymask

    table = read_observables(obs_table)
    mask = read_skymask(skymask, station_id=station_id, layer_prefix=layer_prefix)
    per_epoch, per_sv = predict_visibility(table, mask, interp=interp, rule=rule,
                                           min_fraction=min_fraction, correct_north=correct_north)
    written = write_visibility(per_epoch, output, per_sv=per_sv, summary_path=summary_path,
                               overwrite=overwrite, params={"skymask": Path(skymask).name,
                                                            "station_id": mask.station_id},
                               inputs=[obs_table, skymask])
    if progress_enabled(ctx, quiet):
        vis = per_sv[per_sv["pred_class"] == "visible"]["sv"].astype(str).tolist()
        inv = per_sv[per_sv["pred_class"] == "invisible"]["sv"].astype(str).tolist()
        unk = per_sv[per_sv["pred_class"] == "unknown"]["sv"].astype(str).tolist()
        click.echo(f"station {mask.station_id or '?'}: {len(vis)} visible, {len(inv)} invisible, "
                   f"{len(unk)} unknown satellites; written {', '.join(map(str, written))}")
        click.echo(f"  visible: {', '.join(vis) or '-'}")
        click.echo(f"  invisible: {', '.join(inv) or '-'}")
        if unk:
            click.echo(f"  unknown (no el/az or mask): {', '.join(unk)}")


def _register_to_rinex():
    """``gisvis gnss to-rinex`` lives in :mod:`gisvis.cli.gnss_rinex`; it joins the group here."""
    from gisvis.cli.gnss_rinex import to_rinex

    gnss.add_command(to_rinex)


_register_to_rinex()
