"""``gisvis demo``: the whole pipeline on the bundled sample scene."""

import click

from gisvis.cli.options import overwrite_opt, progress_enabled, quiet_opt


@click.command("demo")
@click.option("--out", "out_dir", default="demo_out", show_default=True,
              type=click.Path(file_okay=False), help="Output folder.")
@overwrite_opt
@quiet_opt
@click.pass_context
def demo(ctx, out_dir, overwrite, quiet):
    """Run every stage on the sample scene and write the outputs into OUT."""
    from gisvis.demo import run_demo

    paths = run_demo(out_dir, overwrite=overwrite, quiet=not progress_enabled(ctx, quiet))
    for name, path in paths.items():
        click.echo(f"{name}: {path}")
