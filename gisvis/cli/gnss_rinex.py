"""``gisvis gnss to-rinex``: a GnssLogger log as a RINEX 3.03 observation file.

Layer 11 (faces): a thin wrapper over :func:`gisvis.gnss.rinex_writer.write_rinex_obs`
(registered on the ``gisvis gnss`` group by :mod:`gisvis.cli.gnss`).  The file is what a
peer tool (RTKLIB's ``rnx2rtkp`` / ``convbin``) reads; the console line says what was
written and which rows were left out, and why.
"""

from __future__ import annotations

import click

from gisvis.cli.options import (
    measurement_filter_options,
    output_option,
    overwrite_opt,
    progress_enabled,
    quiet_opt,
    wraps_api,
)


@wraps_api("gisvis.gnss.rinex_writer:write_rinex_obs")
@click.command("to-rinex")
@click.argument("log", type=click.Path(dir_okay=False))
@output_option("RINEX 3.03 observation file (.obs, .23o, .rnx; .gz is compressed).")
@click.option("--marker-name", "marker_name", default=None,
              help="MARKER NAME of the RINEX header (default the log's file stem).")
@measurement_filter_options
@overwrite_opt
@quiet_opt
@click.pass_context
def to_rinex(ctx, log, output, marker_name, overwrite, quiet, **filters):
    """Write the measurements of a GnssLogger LOG as RINEX 3.03 observations.

    Every constellation and band of the log; C (pseudorange), L (carrier phase, where
    the accumulated delta range is valid), D (Doppler) and S (C/N0) per signal, for the
    rows that pass the measurement checks (the same flags as 'gisvis position').
    """
    from gisvis.gnss.rinex_writer import write_rinex_obs

    res = write_rinex_obs(log, output, overwrite=overwrite, marker_name=marker_name, **filters)
    if progress_enabled(ctx, quiet):
        types = "; ".join(f"{s}: {' '.join(t)}" for s, t in res.obs_types.items())
        click.echo(f"{res.source}: {res.n_epochs} epochs, {res.n_records} satellite records "
                   f"written to {res.path} ({types})")
        for reason, n in res.dropped.items():
            click.echo(f"  left out: {n} rows ({reason})")
