"""The ``gisvis`` group: global options, error handling, command registration.

Layer 11 (faces).  Nothing escapes as a traceback without ``-v``:

* errors derived from :class:`gisvis.errors.GisvisError` (and OS/memory errors from
  bad input) print as one line, ``Error: <message>``, and exit with status 1;
* any other exception is a bug: it prints ``Error: internal error in <command>:
  <type>: <message>; rerun with -v and report it`` and exits with status 2;
* ``-v`` shows the traceback in both cases.

Messages name what the user typed: an API parameter name in a message
(``res_m``) becomes the flag given on the command line (``--res-m``, or the old
spelling ``--res`` when that is what was typed), and numpy scalar reprs
(``np.float64(358000.0)``) print as plain numbers.

Library log lines go through :mod:`logging` and are silent unless ``-v`` (INFO)
or ``-vv`` (DEBUG); a :class:`~gisvis.errors.GisvisWarning` prints as one
``Warning: <message>`` line (``-q`` silences it), other libraries' warnings only
with ``-v``.

Commands import their implementation lazily so ``gisvis --help`` stays fast; a
command module that fails to import is reported like any other internal error
(a broken command must not vanish from ``--help``).

Each command names the public function it wraps
(:func:`gisvis.cli.options.wraps_api`); ``tests/cli/test_twins.py`` checks that
its flags and that function's parameters match.
"""

from __future__ import annotations

import logging
import re
import sys
import traceback
import warnings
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


# numpy scalar reprs in messages, e.g. "np.float64(358000.0)" -> "358000.0"
_NP_SCALAR = re.compile(r"\bnp\.(?:float|int|uint|bool_?)\d*\(([^()]*)\)")
_USER_ERRORS = (OSError, MemoryError)


class GisvisGroup(click.Group):
    """A group that loads commands lazily and turns every error into one line."""

    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        target = COMMANDS.get(name)
        if target is None:
            return None
        mod, attr = target.split(":")
        return getattr(import_module(mod), attr)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """Run the group; an exception click does not handle becomes one line and an exit."""
        argv = list(sys.argv[1:] if args is None else args)
        try:
            return super().main(argv, prog_name, complete_var, standalone_mode, **extra)
        except KeyboardInterrupt:
            click.echo("Aborted.", err=True)
            sys.exit(130)
        except Exception as exc:  # noqa: BLE001 - the last line of defence, by design
            from gisvis.errors import GisvisError
            if _verbosity(argv) > 0:
                traceback.print_exc()
            path, cmd = _leaf_command(self, argv)
            if isinstance(exc, (GisvisError, *_USER_ERRORS)):
                msg = user_message(str(exc) or type(exc).__name__, cmd, argv)
                click.echo(f"Error: {msg}", err=True)
                sys.exit(1)
            where = " ".join(["gisvis", *path])
            msg = _NP_SCALAR.sub(r"\1", str(exc)).replace("\n", " ")
            click.echo(f"Error: internal error in {where}: {type(exc).__name__}: {msg}; "
                       "rerun with -v and report it", err=True)
            sys.exit(2)


def _verbosity(argv) -> int:
    """-v/-q count among the global options (before the command name)."""
    n = 0
    for a in argv:
        if not a.startswith("-"):
            break
        if a in ("--verbose",):
            n += 1
        elif a in ("--quiet",):
            n -= 1
        elif re.fullmatch(r"-[vq]+", a):
            n += a.count("v") - a.count("q")
    return n


def _leaf_command(group, argv):
    """The (names, command) the arguments select, as far as they resolve."""
    path, cmd = [], group
    ctx = click.Context(group, resilient_parsing=True)
    for a in argv:
        if a.startswith("-") or not isinstance(cmd, click.Group):
            continue
        try:
            sub = cmd.get_command(ctx, a)
        except Exception:  # noqa: BLE001 - a broken module: keep what resolved
            path.append(a)
            return path, None
        if sub is None:
            continue
        path.append(a)
        cmd = sub
    return path, cmd


def user_message(message: str, command=None, argv=()) -> str:
    """An error message as the command-line user should read it.

    API parameter names (``res_m``) become the flag that was typed (or the
    command's spelling of it), and numpy scalar reprs become plain numbers.

    Parameters
    ----------
    message : str
        The exception's message.
    command : click.Command, optional
        The command that ran; without it only the numbers are cleaned.
    argv : sequence of str
        The arguments given, to prefer the spelling the user typed.

    Returns
    -------
    str
    """
    message = _NP_SCALAR.sub(r"\1", message)
    if command is None:
        return message
    typed, default = {}, {}
    for p in command.params:
        if not isinstance(p, click.Option):
            continue
        target = getattr(p, "target", p.name)
        longs = [o for o in p.opts if o.startswith("--")]
        for o in longs:
            if any(a == o or a.startswith(o + "=") for a in argv):
                typed[target] = o
        if longs and not hasattr(p, "target"):
            default[target] = max(longs, key=len)
    names = {**default, **typed}
    # only names with an underscore: "output" or "step" are ordinary words in messages
    names = {k: v for k, v in names.items() if k and "_" in k}
    if not names:
        return message
    pat = re.compile(r"(?<![\w.-])(" + "|".join(map(re.escape, sorted(names, key=len,
                                                                       reverse=True)))
                     + r")(?![\w-])")
    return pat.sub(lambda m: names[m.group(1)], message)


def _show_warning(quiet: bool, verbose: bool):
    """A ``warnings.showwarning`` for the CLI: one line per gisvis warning."""
    from gisvis.errors import GisvisWarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, GisvisWarning):
            if not quiet:
                text = _NP_SCALAR.sub(r"\1", str(message))
                click.echo(f"Warning: {text}", err=True)
        elif verbose:
            click.echo(warnings.formatwarning(message, category, filename, lineno, line),
                       err=True, nl=False)
    return show


def _compiling_echo(root: click.Context):
    """The callback of :func:`gisvis._jit.compile_notice`: the line on stderr unless quiet.

    Quiet is the command's ``--quiet`` or the global ``-q``, read when the line is due
    (the command's own options are parsed after this group's).  The line is for a person
    at a terminal or reading a log, so it goes only to a stderr that is a file of the
    process: an in-process runner that captures output in memory (click's ``CliRunner``)
    keeps exactly the command's own output, cold cache or warm.
    """
    def echo(message: str) -> None:
        from gisvis.cli.options import progress_enabled

        try:
            sys.stderr.fileno()
        except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation: in memory
            return
        ctx = click.get_current_context(silent=True) or root  # None in a worker thread
        if progress_enabled(ctx, bool(ctx.params.get("quiet")) if ctx is not root else False):
            click.echo(message, err=True)
    return echo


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
    # silent unless -v: a library's log line is not a message to the user
    level = logging.CRITICAL + 1 if verbosity <= 0 else max(logging.INFO - 10 * (verbosity - 1),
                                                            logging.DEBUG)
    root = logging.getLogger()
    prev_level, prev_show = root.level, warnings.showwarning
    if not root.handlers:
        logging.basicConfig(format="%(levelname)s %(name)s: %(message)s")
    root.setLevel(level)
    warnings.showwarning = _show_warning(quiet=verbosity < 0, verbose=verbosity > 0)

    def restore():  # the process may go on (a notebook, a test runner): leave it as found
        root.setLevel(prev_level)
        warnings.showwarning = prev_show
    ctx.call_on_close(restore)
    # A first run compiles the command's numba kernels (seconds): say so once, on stderr.
    from gisvis._jit import compile_notice
    ctx.with_resource(compile_notice(_compiling_echo(ctx)))


if __name__ == "__main__":  # pragma: no cover
    cli()
