"""``gisvis simulate``: a simulated smartphone GNSS session on a DSM.

Layer 11 (faces): a thin wrapper over
:func:`gisvis.simulate.scenario.simulate_session` and
:func:`gisvis.simulate.scenario.write_session`.  Each flag is the parameter's
name with dashes (``--duration-s``, ``--rate-hz``, ``--observer-height-m``,
``--mask-deg``, ``--reflections/--no-reflections``); ``--x/--y`` are the two
halves of ``truth_xy``, spelled like every other command's station position.
The old ``--duration``, ``--rate``, ``--height`` and ``--mask`` still work and
warn.
"""

from __future__ import annotations

import click

from gisvis.cli.options import (option, output_option, overwrite_opt, progress_enabled, quiet_opt,
                                wraps_api)


@wraps_api("gisvis.simulate.scenario:simulate_session", "gisvis.simulate.scenario:write_session")
@click.command("simulate")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.option("--x", "x", type=float, required=True, help="Antenna x (DSM CRS).")
@click.option("--y", "y", type=float, required=True, help="Antenna y (DSM CRS).")
@click.option("--start", default="2023-03-14T02:00:00", show_default=True,
              help="Start, ISO date-time UTC.")
@click.option("--start-gps-s", "start_gps_s", type=float, default=None,
              help="Start in GPS seconds; overrides --start.")
@option("--duration-s", "duration_s", old="--duration", type=float, default=300.0,
        show_default=True, help="Session length, s.")
@option("--rate-hz", "rate_hz", old="--rate", type=float, default=1.0, show_default=True,
        help="Epochs per second.")
@click.option("--nav", default=None, type=click.Path(dir_okay=False),
              help="RINEX navigation file (default: synthetic five-constellation ephemeris).")
@click.option("--phone", default="pixel-like", show_default=True,
              help="pixel-like, budget-like or ideal.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Every random draw derives from it (same seed, byte-identical log).")
@option("--observer-height-m", "observer_height_m", old="--height", type=float, default=1.5,
        show_default=True, help="Antenna height above the DSM surface, m.")
@option("--mask-deg", "mask_deg", old="--mask", type=float, default=0.0, show_default=True,
        help="Elevation mask, deg (satellites below are not tracked).")
@click.option("--reflections/--no-reflections", "reflections", default=True, show_default=True,
              help="Blocked signals may arrive by a wall reflection, or are dropped.")
@click.option("--max-reflection-dist-m", "max_reflection_dist_m", type=float, default=80.0,
              show_default=True, help="Farthest reflecting wall searched, m.")
@click.option("--compress", is_flag=True, default=False, help="gzip the log, nav and labels.")
@output_option("Output folder.", folder=True)
@overwrite_opt
@quiet_opt
@click.pass_context
def simulate(ctx, dsm, x, y, output, overwrite, quiet, compress, **sim_kw):
    """Simulate a GnssLogger session at (X, Y) on DSM and write it to the folder OUTPUT."""
    from gisvis.errors import OutputExistsError
    from gisvis.simulate.scenario import session_files, simulate_session, write_session

    if not overwrite:
        existing = [str(p) for p in session_files(output, compress=compress).values() if p.exists()]
        if existing:
            raise OutputExistsError(f"session outputs exist ({', '.join(existing)}); pass --overwrite")
    show = progress_enabled(ctx, quiet)
    s = simulate_session(dsm, (x, y), progress=show, **sim_kw)
    paths = write_session(s, output, overwrite=overwrite, compress=compress)
    if show:
        c = s.params["counts_per_satellite_epoch"]
        click.echo(f"{s.params['n_epochs']} epochs, {s.params['n_valid_rows']} valid measurements "
                   f"({', '.join(f'{k} {v}' for k, v in sorted(c.items()))} satellite-epochs) -> {paths['log']}")
