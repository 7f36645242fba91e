"""``gisvis qgis``: the QGIS Processing plugin -- install it, package it, style outputs.

Layer 11 (faces): thin wrappers over :func:`gisvis.qgis_install.install_plugin`,
:func:`gisvis.qgis_install.package_plugin` and :func:`gisvis.viz.styles.style_outputs`
(which the plugin's algorithms run on their results, so rasters load with the
project's QML styles).
"""

from __future__ import annotations

import click

from gisvis.cli.options import output_option, overwrite_opt, progress_enabled, quiet_opt, wraps_api

_EXE_HELP = ("The gisvis command the plugin runs (default this environment's: "
             "{exe}); changeable later in Processing's options.")


@click.group("qgis")
def qgis():
    """The gisvis Processing provider for QGIS (algorithms gisvis:dembuild, gisvis:skymask,
    gisvis:position, gisvis:shadowmatch)."""


def _executable_opt(f):
    return click.option("--executable", "executable", type=click.Path(dir_okay=False),
                        default=None, help=_EXE_HELP.format(exe="the gisvis beside this "
                                                            "Python"))(f)


@wraps_api("gisvis.qgis_install:install_plugin")
@qgis.command("install-plugin")
@click.option("--profile", "profile", default="default", show_default=True,
              help="QGIS user profile to install into.")
@click.option("--profiles-dir", "profiles_dir", type=click.Path(file_okay=False), default=None,
              help="QGIS's profiles folder (default $QGIS_CUSTOM_CONFIG_PATH/profiles, else "
                   "the platform's, e.g. ~/.local/share/QGIS/QGIS3/profiles).")
@_executable_opt
@quiet_opt
@click.pass_context
def install_plugin(ctx, profile, profiles_dir, executable, quiet):
    """Copy the plugin into a QGIS profile and enable it (restart QGIS to load it)."""
    from gisvis.qgis_install import install_plugin as install

    dest = install(profile, profiles_dir=profiles_dir, executable=executable)
    if progress_enabled(ctx, quiet):
        click.echo(f"installed {dest} (enabled in profile {profile!r})")


@wraps_api("gisvis.qgis_install:package_plugin")
@qgis.command("package")
@output_option("The .zip to write (QGIS: Plugins > Manage and Install > Install from ZIP).")
@_executable_opt
@overwrite_opt
@quiet_opt
@click.pass_context
def package(ctx, output, executable, overwrite, quiet):
    """Write the plugin as a zip that QGIS's 'Install from ZIP' accepts."""
    from gisvis.qgis_install import package_plugin

    path = package_plugin(output, executable=executable, overwrite=overwrite)
    if progress_enabled(ctx, quiet):
        click.echo(f"wrote {path}")


@wraps_api("gisvis.viz.styles:style_outputs")
@qgis.command("style")
@click.argument("run_dir", type=click.Path(file_okay=False))
@quiet_opt
@click.pass_context
def style(ctx, run_dir, quiet):
    """Write the project's QGIS styles for every output in RUN_DIR (.qml beside rasters)."""
    from gisvis.viz.styles import style_outputs

    done = style_outputs(run_dir)
    if progress_enabled(ctx, quiet):
        for path, what in done.items():
            click.echo(f"styled {path}: {len(what)} item(s)")
