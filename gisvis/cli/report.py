"""``gisvis report``: a self-contained HTML report of a run folder.

Layer 11 (faces): a thin wrapper over :func:`gisvis.report.build_report`, with
:func:`gisvis.report.write_run_figures` (``--figures``: the figures written
as files are the ones the report embeds, as ``build_report(figures=...)``
takes them) and :func:`gisvis.viz.styles.style_outputs` (``--style``).
"""

import click

from gisvis.cli.options import output_option, overwrite_opt, progress_enabled, quiet_opt, wraps_api


@wraps_api("gisvis.report:build_report", "gisvis.report:write_run_figures",
           "gisvis.viz.styles:style_outputs")
@click.command("report")
@click.argument("run_dir", type=click.Path(file_okay=False))
@output_option("HTML file [default: RUN_DIR/report.html].", default=None)
@click.option("--title", default=None, help="Report title.")
@click.option("--figures", "figures", is_flag=True, default=False,
              help="Also write PNG/SVG figures and the 3D scene into RUN_DIR/figures; the report "
                   "embeds those PNGs.")
@click.option("--scene/--no-scene", "scene", default=True, show_default=True,
              help="With --figures: also the 3D scene of the first station.")
@click.option("--screenshot/--no-screenshot", "screenshot", default=None,
              help="With --figures: render the 3D scene to PNG (default: when off-screen "
                   "rendering works here).")
@click.option("--dpi", "dpi", type=float, default=None,
              help="Resolution of the PNGs (default 90 embedded, 120 with --figures).")
@click.option("--style", "style", is_flag=True, default=False,
              help="Also write QGIS styles (.qml, GeoPackage layer_styles) for RUN_DIR.")
@overwrite_opt
@quiet_opt
@click.pass_context
def report(ctx, run_dir, output, title, figures, scene, screenshot, dpi, style, overwrite, quiet):
    """Write the HTML report of RUN_DIR (figures and tables inline)."""
    from gisvis.report import build_report, write_run_figures

    show = progress_enabled(ctx, quiet)
    dpi_kw = {} if dpi is None else {"dpi": dpi}
    if style:
        from gisvis.viz.styles import style_outputs
        for path, what in style_outputs(run_dir).items():
            if show:
                click.echo(f"styled {path}: {len(what)} layer(s)")
    written = None
    if figures:
        written = write_run_figures(run_dir, overwrite=overwrite, scene=scene,
                                    screenshot=screenshot, **dpi_kw)
        if show:
            for name, paths in written.items():
                click.echo(f"figure {name}: {', '.join(p.name for p in paths)}")
    path = build_report(run_dir, output, overwrite=overwrite, title=title, figures=written,
                        **dpi_kw)
    if show:
        click.echo(f"report: {path}")
