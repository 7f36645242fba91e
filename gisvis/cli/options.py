"""Options shared by several commands."""

import click

overwrite_opt = click.option("--overwrite", is_flag=True, default=False,
                             help="Replace existing outputs.")
quiet_opt = click.option("--quiet", is_flag=True, default=False,
                         help="No progress bar.")
output_opt = click.option("-o", "--output", "output", required=True,
                          type=click.Path(dir_okay=False), help="Output file.")
crs_opt = click.option("--crs", default=None,
                       help="CRS of the input when the file has none, e.g. EPSG:28992.")


def progress_enabled(ctx: click.Context, quiet: bool = False) -> bool:
    """Progress bars show unless ``--quiet`` or the global ``-q`` was given."""
    root = ctx.find_root().obj or {}
    return not (quiet or root.get("verbosity", 0) < 0)


# -- batch commands: executor, resume, default-subcommand groups -----------------------------
def executor_options(f):
    """``--workers N`` / ``--scheduler ADDRESS`` (at most one; neither = in-process)."""
    f = click.option("--scheduler", "scheduler", default=None, metavar="ADDRESS",
                     help="Run on a running dask cluster, e.g. tcp://10.0.0.5:8786 "
                          "(workers must see the same paths).")(f)
    f = click.option("--workers", "workers", type=click.IntRange(min=1), default=None,
                     help="Run on a local dask cluster of N single-threaded worker "
                          "processes.")(f)
    return f


resume_opt = click.option("--resume/--no-resume", default=True, show_default=True,
                          help="Continue an interrupted run with the same parameters.")


def echo_dashboard(client, show: bool) -> None:
    """Print the dask dashboard link (stderr) of ``client`` when there is one."""
    if client is None or not show:
        return
    try:
        link = client.dashboard_link
    except Exception:  # no dashboard (bokeh missing or disabled)
        link = None
    if link:
        click.echo(f"dask dashboard: {link}", err=True)


class DefaultCommandGroup(click.Group):
    """A group that runs ``default_command`` when the first argument is no subcommand.

    ``gisvis position LOG ...`` keeps working next to ``gisvis position batch
    ...``: an argument list that does not start with a subcommand name (or
    ``--help``) is routed to the (hidden) default command.
    """

    def __init__(self, *args, default_command: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.default_command = default_command

    def parse_args(self, ctx, args):
        if (self.default_command and args and args[0] not in self.commands
                and args[0] not in ctx.help_option_names):
            args = [self.default_command, *args]
        return super().parse_args(ctx, args)


def _apply(f, opts):
    for o in reversed(opts):
        f = o(f)
    return f


def session_batch_options(help_output: str):
    """``-o OUT_DIR``, ``--errors``, executor, ``--resume``, ``--overwrite``, ``--quiet``.

    The tail of ``gisvis position batch`` and ``gisvis shadow-match batch``.
    """
    opts = [
        click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False),
                     help=help_output),
        click.option("--errors", "errors", type=click.Choice(["continue", "raise"]),
                     default="continue", show_default=True,
                     help="Go on after a failing session, or stop at the first."),
        click.option("--summary-format", "summary_format",
                     type=click.Choice(["gpkg", "parquet"]), default="gpkg", show_default=True,
                     help="Merged point summary: GeoPackage or GeoParquet."),
        executor_options, resume_opt, overwrite_opt, quiet_opt,
    ]
    return lambda f: _apply(f, opts)


def echo_session_batch(ctx: click.Context, summary, table, show: bool, also: str) -> None:
    """Report a session batch: warnings, failures, the summary line; exit 1 on failure.

    ``also`` names the other summary output, e.g. ``".gpkg"``.
    """
    failed = table[table["status"] == "failed"]
    if show:
        for r in table.itertuples():
            if r.warnings:
                click.echo(f"Warning: {r.session_id}: {r.warnings}", err=True)
        for r in failed.itertuples():
            click.echo(f"failed {r.session_id}: {r.error}", err=True)
        click.echo(f"{summary.output} (+ {also}): written; {summary.line('sessions')}, "
                   f"{len(failed)} failed")
    if len(failed):
        click.echo(f"Error: {len(failed)} of {len(table)} session(s) failed (see {summary.output}); "
                   "rerun the same command to retry them", err=True)
        ctx.exit(1)


def shadow_match_options(f):
    """Shadow-matching parameters of ``gisvis shadow-match`` and its ``batch`` (API names)."""
    return _apply(f, [
        click.option("--half-width", "half_width_m", type=float, default=30.0, show_default=True,
                     help="Candidate grid half width, m."),
        click.option("--spacing", "spacing_m", type=float, default=1.0, show_default=True,
                     help="Candidate spacing, m (a multiple of the DSM cell size)."),
        click.option("--mask", "mask_deg", type=float, default=15.0, show_default=True,
                     help="Elevation mask, degrees."),
        click.option("--cn0-mid", "cn0_mid_dbhz", type=float, default=35.0, show_default=True,
                     help="C/N0 of LOS probability 0.5, dB-Hz."),
        click.option("--cn0-scale", "cn0_scale_db", type=float, default=3.0, show_default=True,
                     help="Logistic scale of the C/N0 -> LOS probability, dB."),
        click.option("--cn0-mid-slope", "cn0_mid_slope_db", type=float, default=0.0,
                     show_default=True,
                     help="Elevation dependence of the middle: + slope * (sin(el) - 0.5), dB."),
        click.option("--estimator", type=click.Choice(["max-mean", "weighted"]), default="max-mean",
                     show_default=True,
                     help="Mean of the max-score nodes, or softmax-weighted mean."),
        click.option("--per-epoch", "per_epoch", is_flag=True, default=False,
                     help="Write one band per epoch instead of the session score."),
        click.option("--flat-fallback/--no-flat-fallback", "flat_fallback", default=True,
                     show_default=True,
                     help="Return the initial position when the score surface is flat (open sky)."),
        click.option("--flat-share", "flat_share", type=float, default=0.5, show_default=True,
                     help="Flat when the max-score nodes are at least this share of the candidates."),
        click.option("--flat-contrast", "flat_contrast", type=float, default=1.0,
                     show_default=True,
                     help="Flat when the best node explains fewer satellites per epoch than this "
                          "more than the median node."),
    ])
