"""The ``gisvis`` command-line program (one click group, one module per command)."""
