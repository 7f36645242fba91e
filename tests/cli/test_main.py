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
        assert r.exit_code != 0
        assert isinstance(r.exception, ImportError) and "some_dependency" in str(r.exception)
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
