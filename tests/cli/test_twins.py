"""The command line is the twin of the Python API (issue #16, "CLI and API drift").

Every click command of ``gisvis`` names the public function(s) it wraps
(:func:`gisvis.cli.options.wraps_api`).  Walking them all, this test fails when

* a flag is no parameter of those functions (its name with dashes -> underscores);
* a parameter has no flag, and neither a ``CLI:`` note in its docstring entry
  nor an entry (with the reason) in :data:`NO_FLAG` below;
* a flag's default differs from the function's default;
* one flag name is spelled for two different things in two commands (different
  type, or a different help text where the help is not command-specific).

The old spellings (hidden aliases) are checked one by one: each still parses
into its new parameter and prints one deprecation line.  The commands whose
callbacks forward ``**kwargs`` are run against a recording stand-in of their
function: every flag, given a non-default value, must arrive there.
"""

from __future__ import annotations

import importlib
import inspect
import re

import click
import pytest
from click.testing import CliRunner

from gisvis.cli.main import cli
from gisvis.cli.options import OldSpelling

# Parameters without a flag, and why.  Key: (wrapped function, parameter) for a reason that
# holds wherever the function is wrapped, (command, parameter) for one command only.
NO_FLAG = {
    # in-memory objects a command line cannot give
    ("gisvis.gnss.observables:write_observables", "obs"): "the Observables just computed",
    ("gisvis.method.predict:write_visibility", "per_epoch"): "the table just predicted",
    ("gisvis.method.predict:write_visibility", "per_sv"): "the table just predicted",
    ("gisvis.method.predict:write_visibility", "params"): "provenance the command fills in",
    ("gisvis.method.predict:write_visibility", "inputs"): "provenance: the command's input files",
    ("gisvis.simulate.scenario:write_session", "session"): "the Session just simulated",
    ("gisvis.shadow.match:shadow_match", "obs"): "built from LOG by shadow_match_log",
    ("gisvis.shadow.match:shadow_match", "initial_xy"): "from --initial via shadow_match_log",
    ("gisvis.shadow.match:shadow_match", "expected"): "a per-epoch table of satellites",
    ("gisvis.shadow.match:shadow_match", "hgrid"): "a precomputed HorizonGrid (Python reuse)",
    ("gisvis.shadow.match:shadow_match", "covariance"): "a 2 x 2 matrix of the initial position",
    ("gisvis.shadow.match:shadow_match", "sigma_k"): "only used with covariance (no flag)",
    # fixed by the way the command calls it
    ("gisvis.shadow.match:shadow_match", "obs_north"):
        "shadow_match_log builds obs with add_el_az, whose azimuths are true north",
    ("gisvis.gnss.observables:compute_observables", "max_age_s"):
        "a per-constellation dict of ephemeris ages; the defaults serve every log",
    ("gisvis.batch.dem_streamed:build_dem_streamed", "chunk_size"):
        "points per read (memory tuning); --chunk-size would clash with horizon batch's "
        "(stations per chunk)",
    ("simulate", "truth_xy"): "given as --x/--y",
    # a batch takes these per session, from its sessions table
    ("position batch", "log"): "per session (sessions table)",
    ("position batch", "truth"): "per session (sessions table)",
    ("position batch", "station_id"): "per session: the session id",
    ("shadow-match batch", "log"): "per session (sessions table)",
}

# Flags that are no parameter of the wrapped functions, and why.  Key: (command, flag name).
NOT_A_PARAMETER = {
    ("simulate", "x"): "x of truth_xy, spelled like horizon point's --x",
    ("simulate", "y"): "y of truth_xy, spelled like horizon point's --y",
    ("dem build", "streamed"): "picks build_dem_streamed instead of build_dem",
    ("report", "style"): "also runs style_outputs (which takes only run_dir)",
}

# Flags whose default is not the function's, and why.
DEFAULT_DIFFERS = {
    ("report", "figures"): "a switch: write the figures, then pass them as build_report(figures=)",
}

# Every command writes through these; the function's name for the output differs.
OUTPUT_PARAMS = ("output", "out_dir", "path")
# --quiet silences a command's report lines, and is passed on as quiet= or progress=.
QUIET_PARAMS = ("quiet", "progress")

# Flags whose help is worded per command, and why (the same parameter, the command's own role).
COMMAND_SPECIFIC_HELP = {
    "output": "which file or folder the command writes",
    "x": "whose position: observer, grid centre or antenna",
    "y": "whose position: observer, grid centre or antenna",
    "nav": "required for shadow matching, one file for the simulator, defaults in a batch",
    "dsm": "required for shadow matching, optional for positioning",
    "initial": "in a batch, the default of sessions that give none",
    "observer_height_m": "eye, phone or antenna",
    "mode": "the default differs (ray / sector) and the help says why",
    "mask_deg": "what the elevation mask drops: classification, scoring, tracking",
    "station_id": "the id written (horizon point, position) or the one read (gnss predict)",
}


def _resolve(target: str):
    mod, qual = target.split(":")
    obj = importlib.import_module(mod)
    for part in qual.split("."):
        obj = getattr(obj, part)
    return obj


def _commands(group=cli, path=()):
    ctx = click.Context(group)
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        if isinstance(cmd, click.Group):
            assert not [p for p in cmd.params if p.expose_value], f"{name}: options on a group"
            yield from _commands(cmd, (*path, name))
        else:
            yield " ".join((*path, name)), cmd


COMMANDS = dict(_commands())


def _cli_notes(func) -> dict:
    """Parameter -> its ``CLI:`` note, from the numpydoc Parameters section of ``func``."""
    doc = inspect.getdoc(func) or ""
    m = re.search(r"^Parameters\n-+\n(.*?)(?=^\S[^\n]*\n-+\n|\Z)", doc, re.DOTALL | re.MULTILINE)
    notes, names = {}, []
    for line in (m.group(1) if m else "").splitlines():
        if line and not line[0].isspace():  # "a, b : type"
            names = [n.strip().lstrip("*") for n in line.split(" : ")[0].split(",")]
        elif "CLI:" in line:
            notes.update(dict.fromkeys(names, line.split("CLI:", 1)[1].strip()))
    return notes


def _parameters(target: str) -> dict:
    """Public named parameters of ``target`` (no self, no ``*args/**kwargs``, no ``_private``)."""
    sig = inspect.signature(_resolve(target))
    return {n: p for n, p in sig.parameters.items()
            if n != "self" and not n.startswith("_")
            and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}


def _flag_name(param: click.Parameter) -> str:
    if isinstance(param, click.Argument):
        return param.name
    return max(param.opts, key=len).lstrip("-").replace("-", "_")


def _flags(cmd) -> dict:
    """Flag name -> click parameter, for what reaches the callback (not the hidden old spellings)."""
    return {_flag_name(p): p for p in cmd.params if p.expose_value}


def test_every_command_names_what_it_wraps():
    assert len(COMMANDS) >= 12
    for name, cmd in COMMANDS.items():
        targets = getattr(cmd, "__wrapped_api__", None)
        assert targets, f"gisvis {name}: no @wraps_api"
        for t in targets:
            assert callable(_resolve(t)), t


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_flags_are_parameters(name):
    cmd = COMMANDS[name]
    params = set().union(*(_parameters(t) for t in cmd.__wrapped_api__))
    for flag, p in _flags(cmd).items():
        if flag == "output":
            assert params & set(OUTPUT_PARAMS), f"gisvis {name} -o: no output parameter"
        elif flag == "quiet":
            continue  # the face's own switch (report lines), passed on where there is one
        elif (name, flag) not in NOT_A_PARAMETER:
            assert flag in params, (f"gisvis {name} --{flag.replace('_', '-')}: not a parameter of "
                                    f"{', '.join(cmd.__wrapped_api__)}")
            # the callback gets it under the parameter's name too
            assert p.name == flag, f"gisvis {name} --{flag}: passed on as {p.name!r}"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_parameters_have_flags_or_a_reason(name):
    cmd = COMMANDS[name]
    flags = set(_flags(cmd))
    missing = []
    for t in cmd.__wrapped_api__:
        notes = _cli_notes(_resolve(t))
        for n in _parameters(t):
            covered = (n in flags or n in notes or (t, n) in NO_FLAG or (name, n) in NO_FLAG
                       or (n in OUTPUT_PARAMS and "output" in flags)
                       or (n in QUIET_PARAMS and "quiet" in flags))
            if not covered:
                missing.append(f"{t}({n})")
    assert not missing, f"gisvis {name}: no flag and no reason for {', '.join(missing)}"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_flag_defaults_are_the_function_defaults(name):
    cmd = COMMANDS[name]
    sigs = [_parameters(t) for t in cmd.__wrapped_api__]
    for flag, p in _flags(cmd).items():
        if isinstance(p, click.Argument) or p.required or p.default is None or p.multiple:
            continue  # None: the function's own default applies
        if (name, flag) in DEFAULT_DIFFERS:
            continue
        defaults = [s[flag].default for s in sigs
                    if flag in s and s[flag].default is not inspect.Parameter.empty]
        if defaults:
            assert p.default in defaults, (f"gisvis {name} --{flag}: default {p.default!r}, "
                                           f"the function's {defaults}")


def test_one_flag_one_meaning_across_commands():
    seen = {}
    for name, cmd in COMMANDS.items():
        for flag, p in _flags(cmd).items():
            if isinstance(p, click.Argument):
                continue
            seen.setdefault(flag, []).append((name, p))
    for flag, uses in seen.items():
        types = {(type(p.type).__name__, tuple(getattr(p.type, "choices", ())))
                 for _, p in uses}
        assert len(types) == 1, f"--{flag}: types {types} in {[n for n, _ in uses]}"
        if flag not in COMMAND_SPECIFIC_HELP:
            helps = {p.help for _, p in uses}
            assert len(helps) == 1, f"--{flag} means different things: " + "; ".join(
                f"{n}: {p.help!r}" for n, p in uses)


def test_crs_is_the_input_crs_wherever_it_appears():
    # --crs once meant the report CRS in `gisvis position`; it is now --output-crs there.
    uses = [name for name, cmd in COMMANDS.items() if "crs" in _flags(cmd)]
    assert "position session" not in uses and "position batch" not in uses
    for name in uses:
        assert "CRS of the input" in _flags(COMMANDS[name])["crs"].help
    assert "output_crs" in _flags(COMMANDS["position session"])


def test_no_hidden_flags_but_old_spellings():
    for name, cmd in COMMANDS.items():
        for p in cmd.params:
            if getattr(p, "hidden", False):
                assert not p.expose_value, f"gisvis {name} {p.opts}: hidden but passed on"


def test_cli_notes_are_read_from_numpydoc():
    def f(a, track=None, *, b=1):
        """Doc.

        Parameters
        ----------
        a : int
        track, b : optional
            Something.  CLI: none (in-memory).

        Returns
        -------
        None
        """
    assert _cli_notes(f) == {"track": "none (in-memory).", "b": "none (in-memory)."}


# -- the default subcommands show, and the defaults that differ say why ------------------------
@pytest.mark.parametrize("group", ["position", "shadow-match"])
def test_session_subcommand_is_listed(group):
    r = CliRunner().invoke(cli, [group, "--help"])
    assert r.exit_code == 0
    commands = r.output.split("Commands:")[1].split()
    assert "session" in commands and "batch" in commands


def test_mode_help_says_why_the_defaults_differ():
    ray = _flags(COMMANDS["horizon point"])["mode"]
    sector = _flags(COMMANDS["position session"])["mode"]
    assert (ray.default, sector.default) == ("ray", "sector")
    assert "looking at a station" in ray.help
    assert "satellite prediction" in sector.help
    # and they are the functions' own defaults
    from gisvis.horizon import compute_horizon
    from gisvis.pipelines.position import run_position

    assert inspect.signature(compute_horizon).parameters["mode"].default == "ray"
    assert inspect.signature(run_position).parameters["mode"].default == "sector"


@pytest.mark.parametrize("name", sorted(n for n, c in COMMANDS.items()
                                        if "overwrite" in _flags(c)))
def test_every_writer_takes_output_overwrite_quiet(name):
    flags = _flags(COMMANDS[name])
    assert {"output", "overwrite", "quiet"} <= set(flags)
    assert {"-o", "--output"} <= set(flags["output"].opts)


# -- each old spelling still works and warns ---------------------------------------------------
def _old_spellings():
    for name, cmd in COMMANDS.items():
        for p in cmd.params:
            if isinstance(p, OldSpelling):
                yield pytest.param(name, p, id=f"{name} {p.opts[0]}")


def _dummy(p: click.Parameter) -> str:
    """A value that parses for ``p`` and is not its default."""
    choices = list(getattr(p.type, "choices", ()))
    for text in ("7.25", "7", "given.value", *reversed(choices)):  # defaults come first
        try:
            value = p.type.convert(text, p, None)
        except click.BadParameter:
            continue
        if value != p.default:
            return text
    raise AssertionError(f"no test value for {p.opts}")


def _required(cmd) -> list:
    args = []
    for p in cmd.params:
        if isinstance(p, click.Argument):
            args.append("in.file")
        elif p.required:
            args += [p.opts[0], _dummy(p)]
    return args


def _parse(cmd, args):
    with cmd.make_context("gisvis", list(args)) as ctx:
        return dict(ctx.params)


@pytest.mark.parametrize("name, old", list(_old_spellings()))
def test_old_spelling_works_and_warns(name, old, capsys):
    cmd = COMMANDS[name]
    value, base = _dummy(old), _required(cmd)
    new = _parse(cmd, [*base, old.new, value])
    assert capsys.readouterr().err == ""
    got = _parse(cmd, [*base, old.opts[0], value])
    assert capsys.readouterr().err == f"{old.opts[0]} is deprecated; use {old.new}\n"
    assert got == new
    assert got[old.target] != _parse(cmd, base)[old.target]  # the value arrived
    with pytest.raises(click.UsageError, match="give " + old.new):
        _parse(cmd, [*base, old.opts[0], value, old.new, value])


@pytest.fixture
def wall_dsm(tmp_path):
    import numpy as np

    from gisvis.grid import Grid, to_crs
    from gisvis.io.raster import write_raster

    dsm = np.zeros((60, 60))
    dsm[:, 40] = 12.0  # a wall east of the observer
    p = tmp_path / "dsm.tif"
    write_raster(p, dsm, Grid(0.0, 60.0, 1.0, 60, 60, to_crs("EPSG:28992")))
    return p


def test_old_spelling_end_to_end(wall_dsm, tmp_path):
    # `horizon point --step 10` still runs, warns, and gives the mask of `--step-deg 10`
    import numpy as np

    from gisvis.horizon import compute_horizon
    from gisvis.skymask import read_skymask

    api = compute_horizon(wall_dsm, 30.5, 30.5, step_deg=10.0, max_distance_m=50.0)
    for flag in ("--step", "--step-deg"):
        out = tmp_path / f"m{flag}.csv"
        r = CliRunner().invoke(cli, ["horizon", "point", str(wall_dsm), "--x", "30.5", "--y", "30.5",
                                     flag, "10", "--max-distance-m", "50", "-o", str(out),
                                     "--quiet"])
        assert r.exit_code == 0, r.output
        assert ("--step is deprecated; use --step-deg" in r.output) == (flag == "--step")
        got = read_skymask(out)
        np.testing.assert_array_equal(got.az_deg, api.az_deg)
        np.testing.assert_allclose(got.el_deg, api.el_deg, atol=1e-9)
    assert api.n == 36 and api.el_deg.max() > 10  # the wall is in it


# -- the commands that forward **kwargs pass every flag on -------------------------------------
# command -> the function its callback hands the flags to (module attribute it imports)
FORWARDS = {
    "position session": ("gisvis.pipelines.position", "run_position"),
    "position batch": ("gisvis.batch.positions", "position_batch"),
    "shadow-match session": ("gisvis.pipelines.shadow", "shadow_match_log"),
    "shadow-match batch": ("gisvis.batch.shadow_matches", "shadow_batch"),
    "simulate": ("gisvis.simulate.scenario", "simulate_session"),
}
# flags the callback parses or converts before passing them on (checked for presence only)
CONVERTED = {"nav", "sp3", "clk", "initial", "truth"}
GIVEN = {"truth": "1,2", "initial": "3,4"}


class _Called(Exception):
    pass


def _not_default(p: click.Option) -> list:
    """Arguments that give ``p`` a value other than its default."""
    flag = max(p.opts, key=len)
    if p.is_flag:
        if p.secondary_opts:  # --x/--no-x
            return [p.secondary_opts[0] if p.default else p.opts[0]]
        return [flag]
    if isinstance(p.type, click.Choice):
        return [flag, next(c for c in p.type.choices if c != p.default)]
    return [flag, GIVEN.get(p.name, _dummy(p))]


def _bound(func, args, kwargs) -> dict:
    """Argument name -> value of a call of ``func``, ``**kwargs`` flattened."""
    sig = inspect.signature(func)
    out = {}
    for n, v in sig.bind(*args, **kwargs).arguments.items():
        if sig.parameters[n].kind is inspect.Parameter.VAR_KEYWORD:
            out.update(v)
        else:
            out[n] = v
    return out


@pytest.mark.parametrize("name", sorted(FORWARDS))
def test_every_flag_reaches_the_function(name, monkeypatch, tmp_path):
    cmd = COMMANDS[name]
    mod, attr = FORWARDS[name]
    module = importlib.import_module(mod)
    real = getattr(module, attr)

    def record(*args, **kwargs):
        raise _Called(_bound(real, args, kwargs))

    monkeypatch.setattr(module, attr, record)
    # the face's own options, and --executor (opened by the command, passed as an object)
    skip = {"output", "overwrite", "quiet", "executor"}
    # flags that go to the command's other functions (a writer), not to this one
    mine = set(_parameters(f"{mod}:{attr}"))
    others = set().union(*(_parameters(t) for t in cmd.__wrapped_api__)) - mine
    args = ["in.file"] * sum(isinstance(p, click.Argument) for p in cmd.params)
    for flag, p in _flags(cmd).items():
        if isinstance(p, click.Option) and flag not in skip:
            args += _not_default(p)
    args += ["-o", str(tmp_path / "out.x")]
    parsed = _parse(cmd, args)
    r = CliRunner().invoke(cmd, args)
    assert isinstance(r.exception, _Called), r.output
    got = r.exception.args[0]
    for flag, p in _flags(cmd).items():
        if flag in skip or (flag in others and flag not in mine) or (name, flag) in NOT_A_PARAMETER:
            continue
        shown = flag.replace("_", "-")
        assert flag in got, f"gisvis {name} --{shown}: parsed but not passed on"
        if flag not in CONVERTED and not isinstance(p, click.Argument):
            assert got[flag] == parsed[flag], f"gisvis {name} --{shown}"
