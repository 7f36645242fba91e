"""The CLI group: version, verbosity, error handling, command loading."""

import click
import pytest
from click.testing import CliRunner

import gisvis
from gisvis.cli import main as climain
from gisvis.errors import CoverageError


def test_version():
    r = CliRunner().invoke(climain.cli, ["--version"])
    assert r.exit_code == 0 and gisvis.__version__ in r.output


def test_help_lists_registered_commands():
    r = CliRunner().invoke(climain.cli, ["--help"])
    assert r.exit_code == 0
    listed = r.output.split("Commands:")[1].split()
    for name in climain.COMMANDS:
        assert name in listed


# -- a broken command module fails loudly ------------------------------------------------------
def test_a_command_module_that_fails_to_import_is_an_error(monkeypatch):
    real = climain.import_module

    def broken(name):
        if name == "gisvis.cli.report":
            raise ImportError("No module named 'some_dependency'")
        return real(name)

    monkeypatch.setattr(climain, "import_module", broken)
    for args in (["--help"], ["report", "--help"]):
        r = CliRunner().invoke(climain.cli, args)
        assert r.exit_code == 2
        # one line that names the failure, no traceback
        assert r.output.count("\n") == 1 and "Traceback" not in r.output
        assert "internal error" in r.output and "ImportError" in r.output
        assert "some_dependency" in r.output and "rerun with -v" in r.output
    # the other commands still load
    assert CliRunner().invoke(climain.cli, ["dem", "--help"]).exit_code == 0


@pytest.fixture
def failing_cli(monkeypatch):
    @click.command("boom")
    def boom():
        raise CoverageError("observer (1, 2) is outside the DSM")

    monkeypatch.setitem(climain.COMMANDS, "boom", "tests.cli.test_main:_BOOM")
    monkeypatch.setattr(climain.GisvisGroup, "get_command",
                        lambda self, ctx, name: boom if name == "boom" else None)
    return climain.cli


def test_gisvis_error_is_one_line_without_traceback(failing_cli):
    r = CliRunner().invoke(failing_cli, ["boom"])
    assert r.exit_code == 1
    assert r.output.strip() == "Error: observer (1, 2) is outside the DSM"
    assert "Traceback" not in r.output


def test_verbose_shows_traceback(failing_cli):
    r = CliRunner().invoke(failing_cli, ["-v", "boom"])
    assert r.exit_code == 1
    assert "Traceback" in r.output and "CoverageError" in r.output


# -- no traceback, ever, without -v (issue #21) ------------------------------------------------
def _cli_with(monkeypatch, cmd):
    monkeypatch.setattr(climain.GisvisGroup, "get_command",
                        lambda self, ctx, name: cmd if name == cmd.name else None)
    return climain.cli


def test_an_unexpected_exception_is_one_internal_error_line(monkeypatch):
    @click.command("oops")
    def oops():
        {}["missing"]  # a bug, not bad input

    cli = _cli_with(monkeypatch, oops)
    r = CliRunner().invoke(cli, ["oops"])
    assert r.exit_code == 2
    assert r.output == ("Error: internal error in gisvis oops: KeyError: 'missing'; "
                        "rerun with -v and report it\n")
    r = CliRunner().invoke(cli, ["-v", "oops"])
    assert r.exit_code == 2 and "Traceback" in r.output and "KeyError" in r.output


def test_messages_name_the_flag_that_was_typed_and_plain_numbers(monkeypatch):
    import numpy as np

    from gisvis.cli.options import option
    from gisvis.errors import ParameterError

    @click.command("build")
    @option("--res-m", "res_m", old="--res", type=float, default=0.5)
    @click.option("--max-edge-m", "max_edge_m", type=float, default=None)
    def build(res_m, max_edge_m):
        raise ParameterError(f"res_m must be a positive number of metres, got {res_m}; "
                             f"max_edge_m too; at {(np.float64(358000.0), np.int64(3))}")

    cli = _cli_with(monkeypatch, build)
    r = CliRunner().invoke(cli, ["build", "--res", "-1"])
    assert r.exit_code == 1
    assert r.output.splitlines()[-1] == ("Error: --res must be a positive number of metres, "
                                         "got -1.0; --max-edge-m too; at (358000.0, 3)")
    r = CliRunner().invoke(cli, ["build", "--res-m", "-1"])
    assert r.output.splitlines()[-1].startswith("Error: --res-m must be")


def test_library_log_lines_are_silent_unless_verbose(monkeypatch):
    import logging
    import warnings

    from gisvis.errors import GisvisWarning

    runs = []

    @click.command("talk")
    def talk():
        runs.append(1)  # a new text each run: Python shows a warning once per text and place
        logging.getLogger("laspy.lasreader").error("a library's own complaint")
        warnings.warn("3 rows dropped (relax with --max-x)" + " " * len(runs), GisvisWarning)
        warnings.warn(f"numpy internals {len(runs)}", RuntimeWarning)
        click.echo("done")

    cli = _cli_with(monkeypatch, talk)
    root = logging.getLogger()
    saved = root.handlers[:]
    stream = __import__("io").StringIO()
    handler = logging.StreamHandler(stream)
    root.handlers = [handler]
    try:
        r = CliRunner().invoke(cli, ["talk"])
        assert r.exit_code == 0
        assert stream.getvalue() == ""
        assert r.output == "Warning: 3 rows dropped (relax with --max-x) \ndone\n"
        r = CliRunner().invoke(cli, ["-v", "talk"])
        assert "a library's own complaint" in stream.getvalue()
        assert "RuntimeWarning" in r.output
        r = CliRunner().invoke(cli, ["-q", "talk"])
        assert r.output == "done\n"
    finally:
        root.handlers = saved
