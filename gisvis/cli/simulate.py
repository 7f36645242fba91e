"""``gisvis simulate``: a simulated smartphone GNSS session on a DSM.

Thin wrapper over :func:`gisvis.simulate.scenario.simulate_session` and
:func:`gisvis.simulate.scenario.write_session`; options carry the parameter
names (``--x/--y`` -> ``truth_xy``, ``--duration`` -> ``duration_s``,
``--rate`` -> ``rate_hz``, ``--height`` -> ``observer_height_m``,
``--mask`` -> ``mask_deg``, ``-o`` -> ``out_dir``).
"""

from __future__ import annotations

import click

from gisvis.cli.options import overwrite_opt, progress_enabled, quiet_opt


@click.command("simulate")
@click.argument("dsm", type=click.Path(dir_okay=False))
@click.option("--x", "x", type=float, required=True, help="Antenna x (DSM CRS).")
@click.option("--y", "y", type=float, required=True, help="Antenna y (DSM CRS).")
@click.option("--start", default="2023-03-14T02:00:00", show_default=True, help="Start, ISO date-time UTC.")
@click.option("--duration", "duration_s", type=float, default=300.0, show_default=True, help="Seconds.")
@click.option("--rate", "rate_hz", type=float, default=1.0, show_default=True, help="Epochs per second.")
@click.option("--nav", default=None, type=click.Path(dir_okay=False),
              help="RINEX navigation file (default: synthetic five-constellation ephemeris).")
@click.option("--phone", default="pixel-like", show_default=True, help="pixel-like, budget-like or ideal.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--height", "observer_height_m", type=float, default=1.5, show_default=True,
              help="Antenna height above the DSM surface, m.")
@click.option("--mask", "mask_deg", type=float, default=0.0, show_default=True, help="Elevation mask, deg.")
@click.option("--no-reflections", "no_reflections", is_flag=True, default=False,
              help="Drop blocked signals instead of searching wall reflections.")
@click.option("--compress", is_flag=True, default=False, help="gzip the log, nav and labels.")
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder.")
@overwrite_opt
@quiet_opt
@click.pass_context
def simulate(ctx, dsm, x, y, start, duration_s, rate_hz, nav, phone, seed, observer_height_m, mask_deg,
             no_reflections, compress, out_dir, overwrite, quiet):
    """Simulate a GnssLogger session at (X, Y) on DSM and write it to OUT_DIR."""
    from gisvis.errors import OutputExistsError
    from gisvis.simulate.scenario import session_files, simulate_session, write_session

    if not overwrite:
        existing = [str(p) for p in session_files(out_dir, compress=compress).values() if p.exists()]
        if existing:
            raise OutputExistsError(f"session outputs exist ({', '.join(existing)}); pass --overwrite")
    s = simulate_session(dsm, (x, y), start=start, duration_s=duration_s, rate_hz=rate_hz, nav=nav,
                         phone=phone, seed=seed, observer_height_m=observer_height_m,
                         reflections=not no_reflections, mask_deg=mask_deg,
                         progress=progress_enabled(ctx, quiet))
    paths = write_session(s, out_dir, overwrite=overwrite, compress=compress)
    if progress_enabled(ctx, quiet):
        c = s.params["counts_per_satellite_epoch"]
        click.echo(f"{s.params['n_epochs']} epochs, {s.params['n_valid_rows']} valid measurements "
                   f"({', '.join(f'{k} {v}' for k, v in sorted(c.items()))} satellite-epochs) -> {paths['log']}")
