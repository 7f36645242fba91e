"""Options shared by several commands."""

import click

overwrite_opt = click.option("--overwrite", is_flag=True, default=False,
                             help="Replace existing outputs.")
quiet_opt = click.option("--quiet", is_flag=True, default=False,
                         help="No progress bar.")
output_opt = click.option("-o", "--output", "output", required=True,
                          type=click.Path(dir_okay=False), help="Output file.")
crs_opt = click.option("--crs", default=None,
                       help="CRS of the input when the file has none, e.g. EPSG:28992.")


def progress_enabled(ctx: click.Context, quiet: bool = False) -> bool:
    """Progress bars show unless ``--quiet`` or the global ``-q`` was given."""
    root = ctx.find_root().obj or {}
    return not (quiet or root.get("verbosity", 0) < 0)
