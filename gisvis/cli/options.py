"""Options shared by several ``gisvis`` commands, each written once (rasterio's ``rio/options.py``).

Layer 11 (faces): click options only; nothing here computes.

The command line is the twin of the Python API:

* a flag is the wrapped function's parameter name with dashes (``step_deg`` ->
  ``--step-deg``), spelled the same in every command;
* each command names the public function(s) it translates to with
  :func:`wraps_api`; ``tests/cli/test_twins.py`` walks every command and fails
  when a flag is no parameter of them, or a parameter has neither a flag nor a
  reason (a ``CLI:`` note in its docstring entry, or the test's allow-list);
* a renamed flag keeps its old spelling as a hidden alias (:func:`option` with
  ``old=``) that still works and prints one deprecation line to stderr;
* every command that writes takes ``-o/--output``, ``--overwrite`` and
  ``--quiet`` from here.
"""

import contextlib

import click
from click.core import ParameterSource

# ctx.meta is shared by a context and its children: key by the context itself.
_OLD_KEY = "gisvis.cli.options.old_spellings"
_GIVEN = (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)
# click.option attributes an old spelling shares with its new one (it parses the same way).
_PARSE_ATTRS = ("type", "multiple", "is_flag", "flag_value", "nargs", "count")


def wraps_api(*targets: str):
    """Record on a click command the public function(s) it translates to.

    Put it above ``@click.command`` / ``@group.command``.  ``targets`` are
    ``"module:qualname"`` strings (resolved only by the twin test, so the
    command still imports its implementation lazily); the first is the
    command's main function, the others are functions it also calls with
    flags (a writer, a reader, the receiver of ``**kwargs``).

    Examples
    --------
    >>> @wraps_api("gisvis.horizon.sweep:compute_horizon")
    ... @click.command("point")
    ... def point(): ...
    >>> point.__wrapped_api__
    ('gisvis.horizon.sweep:compute_horizon',)
    """
    def deco(cmd: click.Command) -> click.Command:
        cmd.__wrapped_api__ = tuple(targets)
        return cmd
    return deco


def option(*param_decls: str, old=(), **attrs):
    """``click.option`` that also accepts the deprecated spellings ``old``.

    Each old spelling is a hidden option that parses like the new one, prints
    ``--old is deprecated; use --new`` to stderr when given, and stores its
    value into the new option's parameter.  Giving both is a usage error.

    Parameters
    ----------
    *param_decls, **attrs
        As for :func:`click.option`; ``attrs`` may not set ``required``
        (click would reject a missing new spelling before the old one is
        looked at).
    old : str or sequence of str
        Former spellings, e.g. ``"--step"``.
    """
    old = (old,) if isinstance(old, str) else tuple(old)
    if not old:
        return click.option(*param_decls, **attrs)
    if attrs.get("required"):
        raise TypeError(f"{param_decls}: an option with old spellings cannot be required")
    probe = click.Option(param_decls, **attrs)
    name, new = probe.name, max(probe.opts, key=len)
    parse = {k: attrs[k] for k in _PARSE_ATTRS if k in attrs}
    user_callback = attrs.pop("callback", None)

    def given_old(ctx):
        return ctx.meta.setdefault((_OLD_KEY, id(ctx)), {})

    def take_old(ctx, param, value):
        got = given_old(ctx).get(name)
        if got is not None:
            if ctx.get_parameter_source(name) in _GIVEN:
                raise click.BadOptionUsage(new, f"{got[0]} and {new} are one option; give {new} only")
            value = got[1]
        return user_callback(ctx, param, value) if user_callback else value

    def store_old(spelling):
        def cb(ctx, param, value):
            if ctx.get_parameter_source(param.name) not in _GIVEN:
                return
            if ctx.get_parameter_source(name) in _GIVEN:
                raise click.BadOptionUsage(new, f"{spelling} and {new} are one option; give {new} only")
            click.echo(f"{spelling} is deprecated; use {new}", err=True)
            given_old(ctx)[name] = (spelling, value)
        return cb

    def deco(f):
        f = click.option(*param_decls, callback=take_old, **attrs)(f)
        for spelling in old:
            f = click.option(spelling, f"_old_{name}_{spelling.lstrip('-').replace('-', '_')}",
                             cls=OldSpelling, new=new, target=name, hidden=True,
                             expose_value=False, callback=store_old(spelling), **parse)(f)
        return f
    return deco


class OldSpelling(click.Option):
    """The hidden option of a deprecated spelling; ``new`` and ``target`` name its replacement."""

    def __init__(self, *args, new: str, target: str, **kwargs):
        super().__init__(*args, **kwargs)
        self.new, self.target = new, target


# -- outputs: every command that writes takes these three the same way ------------------------
def output_option(help: str = "Output file.", *, folder: bool = False, default=None, old=()):
    """``-o/--output``: the output file (or folder); required unless ``default`` is given."""
    return option("-o", "--output", "output", required=default is None,
                  default=default, show_default=default is not None, old=old,
                  type=click.Path(file_okay=not folder, dir_okay=folder), help=help)


output_opt = output_option()
overwrite_opt = click.option("--overwrite", is_flag=True, default=False,
                             help="Replace existing outputs (never replaced without it).")
quiet_opt = click.option("--quiet", is_flag=True, default=False,
                         help="No progress bar and no report lines (like the global -q).")
crs_opt = click.option("--crs", default=None,
                       help="CRS of the input when the file has none, e.g. EPSG:28992.")


# -- inputs several commands read the same way ---------------------------------------------
nav_opt = click.option("--nav", "nav", multiple=True, type=click.Path(dir_okay=False),
                       help="Broadcast navigation file (RINEX 2/3); repeat for several.")
sp3_opt = click.option("--sp3", "sp3", multiple=True, type=click.Path(dir_okay=False),
                       help="Precise orbit file (SP3); repeat for several.")
clk_opt = click.option("--clk", "clk", multiple=True, type=click.Path(dir_okay=False),
                       help="Precise clock file (RINEX clock), with --sp3; repeat for several.")
initial_crs_opt = click.option("--initial-crs", "initial_crs", default=None,
                               help="CRS of --initial X,Y (default the DSM's).")
truth_crs_opt = click.option("--truth-crs", "truth_crs", default=None,
                             help="CRS of the truth (default the DSM's).")


def measurement_filter_options(f):
    """The measurement filters of every command that reads a phone log, spelled once.

    The parameters of :func:`gisvis.gnss.readers.android.read_android` (and of every
    function above it), with the defaults of :data:`gisvis.gnss.filters.FILTER_DEFAULTS`;
    ``inf`` turns a maximum off.  ``--on-bad-lines`` picks what a truncated or corrupt
    line does.
    """
    return _apply(f, [
        click.option("--max-bias-sigma-ns", "max_bias_sigma_ns", type=float, default=1e7,
                     show_default=True,
                     help="Drop rows whose BiasUncertaintyNanos is above this, ns (inf: off)."),
        click.option("--max-sv-time-sigma-ns", "max_sv_time_sigma_ns", type=float, default=500.0,
                     show_default=True,
                     help="Drop rows whose ReceivedSvTimeUncertaintyNanos is above this, ns."),
        click.option("--max-time-offset-ns", "max_time_offset_ns", type=float, default=1e9,
                     show_default=True, help="Drop rows whose |TimeOffsetNanos| is above this, ns."),
        click.option("--min-pseudorange-m", "min_pseudorange_m", type=float, default=1.0e7,
                     show_default=True, help="Drop pseudoranges shorter than this, m."),
        click.option("--max-pseudorange-m", "max_pseudorange_m", type=float, default=4.5e7,
                     show_default=True, help="Drop pseudoranges longer than this, m."),
        click.option("--min-cn0-dbhz", "min_cn0_dbhz", type=float, default=0.0, show_default=True,
                     help="Drop rows with a C/N0 below this, dB-Hz (0: no floor)."),
        click.option("--drop-multipath/--no-drop-multipath", "drop_multipath", default=False,
                     show_default=True, help="Drop rows whose MultipathIndicator says multipath."),
        click.option("--check-state/--no-check-state", "check_state", default=True,
                     show_default=True,
                     help="Drop rows whose State lacks code lock or the full time of week/day."),
        click.option("--on-bad-lines", "on_bad_lines", type=click.Choice(["error", "skip"]),
                     default="error", show_default=True,
                     help="A truncated or corrupt line: stop with its file and line number, or "
                          "skip it and count it."),
    ])


def candidate_grid_options(f):
    """``--half-width-m`` and ``--spacing-m`` of a candidate grid (horizon grid, shadow matching)."""
    return _apply(f, [
        option("--half-width-m", "half_width_m", old="--half-width", type=float, default=30.0,
               show_default=True, help="Half the side of the square candidate grid, m."),
        option("--spacing-m", "spacing_m", old="--spacing", type=float, default=1.0,
               show_default=True, help="Candidate spacing, m (a multiple of the DSM cell size)."),
    ])


def progress_enabled(ctx: click.Context, quiet: bool = False) -> bool:
    """Progress bars and report lines show unless ``--quiet`` or the global ``-q`` was given."""
    root = ctx.find_root().obj or {}
    return not (quiet or root.get("verbosity", 0) < 0)


def parse_numbers(text: str, n: tuple, what: str) -> tuple:
    """``"X,Y"`` or ``"X,Y,Z"`` -> floats; ``n`` the allowed counts, ``what`` the flag in the error."""
    from gisvis.errors import ParameterError

    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) not in n:
        raise ParameterError(f"{what} must be {' or '.join('X,Y' if k == 2 else 'X,Y,Z' for k in n)}, "
                             f"got {text!r}")
    return v


def parse_initial(text: str):
    """``--initial``: ``"fix"``, ``"wls"`` or an ``(x, y)`` point from ``"X,Y"``."""
    t = text.strip().lower()
    if t in ("fix", "wls"):
        return t
    return parse_numbers(text, (2,), "--initial ('fix', 'wls' or X,Y)")


def _apply(f, opts):
    """Apply the option decorators ``opts`` to ``f``; the first one shows first in --help."""
    for o in reversed(opts):
        f = o(f)
    return f


class _FloatOrNone(click.ParamType):
    """A float, or ``none`` for a parameter whose None means "off"."""

    name = "float|none"

    def convert(self, value, param, ctx):
        if value is None or isinstance(value, float):
            return value
        if str(value).strip().lower() == "none":
            return None
        try:
            return float(value)
        except ValueError:
            self.fail(f"{value!r} is neither a number nor 'none'", param, ctx)


FLOAT_OR_NONE = _FloatOrNone()


# -- the horizon sweep: compute_horizon, horizon_grid, horizon_batch, run_position ------------
_MODE_HELP = {
    "ray": "ray: one ray per azimuth, the exact horizon for looking at a station; "
           "sector: the maximum over each azimuth sector.",
    "sector": "sector: the maximum over each azimuth sector, the conservative mask that "
              "satellite prediction needs (no gap between rays hides a wall); ray: one ray "
              "per azimuth.",
}


def sweep_options(*, mode: str | None, edges: bool, old: bool = True,
                  height_help: str = "Eye height above the DSM surface, m."):
    """The horizon engine's sweep parameters, with the wrapped function's defaults.

    ``mode`` is that function's default ``mode`` (``"ray"`` for the horizon
    commands, ``"sector"`` for positioning; the help says why), or None for a
    function without the parameter (shadow matching sweeps sectors).
    ``edges`` adds ``--edge-policy``, ``--north``, ``--curvature`` and
    ``--refraction-coeff``, for functions that take them.  ``old`` keeps the
    spellings ``--height``, ``--step`` and ``--max-distance`` as deprecated
    aliases (for commands that had them).
    """
    opts = [
        option("--observer-height-m", "observer_height_m", old="--height" if old else (),
               type=float, default=1.5, show_default=True, help=height_help),
        option("--step-deg", "step_deg", old="--step" if old else (), type=float, default=1.0,
               show_default=True, help="Azimuth step, degrees (must divide 360)."),
        option("--max-distance-m", "max_distance_m", old="--max-distance" if old else (),
               type=float, default=300.0, show_default=True,
               help="Range of the horizon search, m."),
    ]
    if mode is not None:
        opts.append(click.option("--mode", "mode", type=click.Choice(["ray", "sector"]),
                                 default=mode, show_default=True, help=_MODE_HELP[mode]))
    if edges:
        opts += [
            click.option("--edge-policy", "edge_policy",
                         type=click.Choice(["ignore", "zero", "unknown"]), default="ignore",
                         show_default=True, help="Elevation where the search leaves the DSM."),
            click.option("--north", type=click.Choice(["grid", "true"]), default="grid",
                         show_default=True, help="Azimuth reference."),
            click.option("--curvature/--no-curvature", default=False, show_default=True,
                         help="Earth curvature and refraction."),
            click.option("--refraction-coeff", "refraction_coeff", type=float, default=0.13,
                         show_default=True, help="Refraction coefficient k."),
        ]
    return lambda f: _apply(f, opts)


# -- batch commands: executor, resume, default-subcommand groups -----------------------------
_EXECUTOR_KEY = "gisvis.cli.options.executor"
_EXECUTOR_OLD = {"--workers": "processes:N", "--scheduler": "tcp://HOST:PORT"}


def _executors_given(ctx) -> list:
    """The ``(flag, spec)`` executor choices made so far on ``ctx``'s command line."""
    return ctx.meta.setdefault((_EXECUTOR_KEY, id(ctx)), [])


def _add_executor(ctx, flag: str, spec: str) -> None:
    got = _executors_given(ctx)
    got.append((flag, spec))
    if len(got) > 1:
        from gisvis.errors import ParameterError
        raise ParameterError(f"give at most one of --executor, --workers, --scheduler (got "
                             f"{', '.join(fl for fl, _ in got)})")


def _add_old_executor(ctx, flag: str, spec: str) -> None:
    click.echo(f"{flag} is deprecated; use --executor {_EXECUTOR_OLD[flag]}", err=True)
    _add_executor(ctx, flag, spec)


def executor_options(f=None, *, old_workers: bool = True):
    """``--executor TEXT`` of every batch command, with its old spellings as hidden aliases.

    ``--executor`` is the ``executor=`` of the batch functions
    (:func:`gisvis.batch.executors.check_executor`): in process (default),
    ``processes:N`` or ``tcp://HOST:PORT``.  The old ``--workers N`` and
    ``--scheduler ADDRESS`` still work: each prints one deprecation line to
    stderr and becomes ``--executor processes:N`` / ``--executor ADDRESS``.
    Giving more than one of the three is an error.  Use as ``@executor_options``,
    or ``@executor_options(old_workers=False)`` in a command whose own
    ``--workers`` means something else (``gisvis dem build``), which then
    turns it into an executor itself where it is the old spelling
    (:func:`old_workers_executor`).
    """
    if f is None:
        return lambda g: executor_options(g, old_workers=old_workers)

    def take(ctx, param, value):
        if ctx.get_parameter_source(param.name) in _GIVEN:
            _add_executor(ctx, "--executor", value)
            return value
        # not given: click processes it after every option that was, so an old one is in
        old = _executors_given(ctx)
        return old[0][1] if old else value

    def store_old(flag, to_spec):
        def cb(ctx, param, value):
            if value is None or ctx.get_parameter_source(param.name) not in _GIVEN:
                return
            _add_old_executor(ctx, flag, to_spec(value))
        return cb

    f = click.option("--scheduler", "_old_executor_scheduler", default=None, hidden=True,
                     expose_value=False, callback=store_old("--scheduler", str))(f)
    if old_workers:
        f = click.option("--workers", "_old_executor_workers", type=click.IntRange(min=1),
                         default=None, hidden=True, expose_value=False,
                         callback=store_old("--workers", lambda n: f"processes:{n}"))(f)
    return click.option("--executor", "executor", default=None, metavar="TEXT",
                        callback=take,
                        help="in-process (default), processes:N, or tcp://HOST:PORT")(f)


def old_workers_executor(ctx: click.Context, workers: int) -> str:
    """``--workers N`` read as the old spelling of ``--executor processes:N``.

    For a command that keeps a ``--workers`` of its own
    (``@executor_options(old_workers=False)``) and where it is the old
    spelling only in some uses (``gisvis dem build --streamed``): prints the
    same deprecation line as the hidden alias, and fails the same way when
    ``--executor`` or ``--scheduler`` was given too.
    """
    from gisvis.errors import ParameterError

    _add_old_executor(ctx, "--workers", f"processes:{workers}")
    if workers < 1:
        raise ParameterError(f"--workers must be a positive integer, got {workers}")
    return f"processes:{workers}"


resume_opt = click.option("--resume/--no-resume", default=True, show_default=True,
                          help="Continue an interrupted run with the same parameters.")


@contextlib.contextmanager
def open_executor(executor, show: bool):
    """:func:`gisvis.batch.executors.get_executor` of a batch command's ``--executor``.

    Prints the dask dashboard link (stderr) when there is one and ``show``;
    the command passes the yielded executor on as ``executor=``.
    """
    from gisvis.batch.executors import get_executor

    with get_executor(executor) as ex:
        link = ex.dashboard_link
        if show and link:
            click.echo(f"dask dashboard: {link}", err=True)
        yield ex


class DefaultCommandGroup(click.Group):
    """A group that runs ``default_command`` when the first argument is no subcommand.

    ``gisvis position LOG ...`` keeps working next to ``gisvis position batch
    ...``: an argument list that does not start with a subcommand name (or
    ``--help``) is routed to the default command, which ``--help`` lists
    beside the others.
    """

    def __init__(self, *args, default_command: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.default_command = default_command

    def parse_args(self, ctx, args):
        if (self.default_command and args and args[0] not in self.commands
                and args[0] not in ctx.help_option_names):
            args = [self.default_command, *args]
        return super().parse_args(ctx, args)


class OnErrorChoice(click.Choice):
    """``fail|skip``; the old ``--errors`` values ``raise|continue`` still parse (as fail|skip)."""

    _OLD = {"raise": "fail", "continue": "skip"}

    def __init__(self):
        super().__init__(["fail", "skip"])

    def convert(self, value, param, ctx):
        return super().convert(self._OLD.get(value, value), param, ctx)


on_error_opt = option("--on-error", "on_error", old="--errors", type=OnErrorChoice(),
                      default="fail", show_default=True,
                      help="A failing item stops the batch (fail), or is recorded in the "
                           "failures table and the batch goes on (skip).")


def session_batch_options(help_output: str):
    """``-o OUT_DIR``, ``--on-error``, executor, ``--resume``, ``--overwrite``, ``--quiet``.

    The tail of ``gisvis position batch`` and ``gisvis shadow-match batch``.
    """
    opts = [
        click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False),
                     help=help_output),
        on_error_opt,
        click.option("--summary-format", "summary_format",
                     type=click.Choice(["gpkg", "parquet"]), default="gpkg", show_default=True,
                     help="Merged point summary: GeoPackage or GeoParquet."),
        executor_options, resume_opt, overwrite_opt, quiet_opt,
    ]
    return lambda f: _apply(f, opts)


def echo_session_batch(ctx: click.Context, summary, table, show: bool, also: str,
                       on_error: str = "fail") -> None:
    """Report a session batch: warnings, failures, the summary line.

    ``also`` names the other summary output, e.g. ``".gpkg"``.  Failed sessions
    (only possible with ``--on-error skip``) print one line each and a closing
    warning; the exit status stays 0, since skipping them was asked for.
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
    if len(failed) and on_error != "skip":  # not expected: "fail" raises at the first
        click.echo(f"Error: {len(failed)} of {len(table)} session(s) failed (see {summary.output}); "
                   "rerun the same command to retry them", err=True)
        ctx.exit(1)
    if len(failed):
        click.echo(f"Warning: {len(failed)} of {len(table)} session(s) failed and were skipped "
                   f"(the failures table of {also}, and {summary.output}); rerun the same "
                   "command to retry them", err=True)


def shadow_match_options(f):
    """Shadow-matching parameters of ``gisvis shadow-match`` and its ``batch``.

    The keywords of :func:`gisvis.shadow.shadow_match` that a command line can
    give (the twin test lists those it cannot, with the reason).
    """
    return _apply(f, [
        candidate_grid_options,
        option("--mask-deg", "mask_deg", old="--mask", type=float, default=15.0,
               show_default=True, help="Elevation mask, degrees."),
        option("--cn0-mid-dbhz", "cn0_mid_dbhz", old="--cn0-mid", type=float, default=35.0,
               show_default=True, help="C/N0 of LOS probability 0.5, dB-Hz."),
        option("--cn0-scale-db", "cn0_scale_db", old="--cn0-scale", type=float, default=3.0,
               show_default=True, help="Logistic scale of the C/N0 -> LOS probability, dB."),
        option("--cn0-mid-slope-db", "cn0_mid_slope_db", old="--cn0-mid-slope", type=float,
               default=0.0, show_default=True,
               help="Elevation dependence of the middle: + slope * (sin(el) - 0.5), dB."),
        click.option("--estimator", type=click.Choice(["max-mean", "weighted"]),
                     default="max-mean", show_default=True,
                     help="Mean of the max-score nodes, or softmax-weighted mean."),
        click.option("--top-k", "top_k", type=click.IntRange(min=1), default=None,
                     help="--estimator weighted: only the k best nodes (default all)."),
        click.option("--temperature", "temperature", type=float, default=None,
                     help="--estimator weighted: softmax temperature (default the number of "
                          "epochs: one disagreeing satellite per epoch costs a factor e)."),
        click.option("--soft-deg", "soft_deg", type=float, default=0.0, show_default=True,
                     help="Logistic scale of the predicted visibility around the horizon, deg "
                          "(0 = hard, the classic method)."),
        click.option("--p-not-received", "p_not_received", type=float, default=0.0,
                     show_default=True,
                     help="LOS probability of a satellite expected but not received."),
        click.option("--dtm", "dtm", type=click.Path(dir_okay=False), default=None,
                     help="Terrain model GeoTIFF for the building-node test (default a local "
                          "ground estimate from the DSM)."),
        click.option("--building-height-m", "building_height_m", type=float, default=2.0,
                     show_default=True,
                     help="Nodes where the DSM is this much above the ground are dropped, m."),
        click.option("--ground-window-m", "ground_window_m", type=float, default=40.0,
                     show_default=True, help="Half width of the DSM ground estimate, m."),
        sweep_options(mode=None, edges=False, old=False,  # new flags here: no old spellings
                      height_help="Phone height above the DSM surface, m."),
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
