"""The ``gisvis`` command-line program (layer 11, a face): one click group, one module per command.

Each command only translates its arguments and calls the public function it wraps (the
README's command table names them); ``gisvis.cli.main:cli`` is the entry point.
"""
