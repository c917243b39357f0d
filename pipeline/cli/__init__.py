"""The ``insgps`` command line: the app (:mod:`pipeline.cli.app`) and one small module per command."""
