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
