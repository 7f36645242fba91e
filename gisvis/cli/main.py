"""The ``gisvis`` group: global options, error handling, command registration.

Layer 11 (faces).  Errors derived from :class:`gisvis.errors.GisvisError` (and
OS/memory errors from bad input) are printed as one line and exit with status
1; ``-v`` shows the traceback.  Commands import their implementation lazily so
``gisvis --help`` stays fast; a command module that fails to import fails
loudly (a broken command must not vanish from ``--help``).

Each command names the public function it wraps
(:func:`gisvis.cli.options.wraps_api`); ``tests/cli/test_twins.py`` checks that
its flags and that function's parameters match.
"""

from __future__ import annotations

import logging
import sys
import traceback
from importlib import import_module

import click

from gisvis import __version__

# name -> "module:attribute"; one thin module per command (rasterio's rio layout).
COMMANDS = {
    "dem": "gisvis.cli.dem:dem",
    "horizon": "gisvis.cli.horizon:horizon",
    "demo": "gisvis.cli.demo:demo",
    "simulate": "gisvis.cli.simulate:simulate",
    "report": "gisvis.cli.report:report",
    "shadow-match": "gisvis.cli.shadow:shadow_match",
    "gnss": "gisvis.cli.gnss:gnss",
    "position": "gisvis.cli.position:position",
    "qgis": "gisvis.cli.qgis:qgis",
}


class GisvisGroup(click.Group):
    """A group that loads commands lazily and turns gisvis errors into one line."""

    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        target = COMMANDS.get(name)
        if target is None:
            return None
        mod, attr = target.split(":")
        return getattr(import_module(mod), attr)

    def invoke(self, ctx):
        from gisvis.errors import GisvisError
        try:
            return super().invoke(ctx)
        except (GisvisError, OSError, MemoryError) as exc:
            verbose = (ctx.obj or {}).get("verbosity", 0) > 0
            if verbose:
                traceback.print_exc()
            msg = str(exc) or type(exc).__name__
            click.echo(f"Error: {msg}", err=True)
            sys.exit(1)


@click.group(cls=GisvisGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="gisvis")
@click.option("-v", "--verbose", "verbose", count=True, help="More logging; tracebacks on error.")
@click.option("-q", "--quiet", "quiet", count=True, help="Less output; no progress bars.")
@click.pass_context
def cli(ctx, verbose, quiet):
    """gisvis: smartphone GNSS visibility from 3D surface models.

    Conventions: azimuth in degrees clockwise from north, elevation in degrees
    above the horizontal, distances in metres.
    """
    verbosity = verbose - quiet
    ctx.ensure_object(dict)
    ctx.obj["verbosity"] = verbosity
    level = logging.WARNING - 10 * verbosity
    logging.basicConfig(level=max(min(level, logging.CRITICAL), logging.DEBUG),
                        format="%(levelname)s %(name)s: %(message)s")


if __name__ == "__main__":  # pragma: no cover
    cli()
