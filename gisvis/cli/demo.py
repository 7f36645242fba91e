"""``gisvis demo``: the whole pipeline on the bundled sample scene.

Layer 11 (faces): a thin wrapper over :func:`gisvis.demo.run_demo`; ``-o/--output``
is its ``out_dir`` (the old ``--out`` still works and warns).
"""

import click

from gisvis.cli.options import output_option, overwrite_opt, progress_enabled, quiet_opt, wraps_api


@wraps_api("gisvis.demo:run_demo")
@click.command("demo")
@output_option("Output folder.", folder=True, default="demo_out", old="--out")
@overwrite_opt
@quiet_opt
@click.pass_context
def demo(ctx, output, overwrite, quiet):
    """Run every stage on the sample scene and write the outputs into the folder OUTPUT."""
    from gisvis.demo import run_demo

    show = progress_enabled(ctx, quiet)
    paths = run_demo(output, overwrite=overwrite, quiet=not show)
    if show:
        for name, path in paths.items():
            click.echo(f"{name}: {path}")
