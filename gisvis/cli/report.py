"""``gisvis report``: a self-contained HTML report of a run folder."""

import click

from gisvis.cli.options import overwrite_opt


@click.command("report")
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("-o", "--output", "output", default=None, type=click.Path(dir_okay=False),
              help="HTML file [default: RUN_DIR/report.html].")
@click.option("--title", default=None, help="Report title.")
@click.option("--figures", "figures", is_flag=True, default=False,
              help="Also write PNG/SVG figures and the 3D scene into RUN_DIR/figures.")
@click.option("--style", "style", is_flag=True, default=False,
              help="Also write QGIS styles (.qml, GeoPackage layer_styles) for RUN_DIR.")
@overwrite_opt
def report(run_dir, output, title, figures, style, overwrite):
    """Write the HTML report of RUN_DIR (figures and tables inline)."""
    from gisvis.report import build_report, write_run_figures

    if style:
        from gisvis.viz.styles import style_outputs
        for path, what in style_outputs(run_dir).items():
            click.echo(f"styled {path}: {len(what)} layer(s)")
    if figures:
        for name, paths in write_run_figures(run_dir, overwrite=overwrite).items():
            click.echo(f"figure {name}: {', '.join(p.name for p in paths)}")
    path = build_report(run_dir, output, overwrite=overwrite, title=title)
    click.echo(f"report: {path}")
