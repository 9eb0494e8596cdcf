"""The ``drod`` command line (``drod.cli.main``); one module per command."""

from drod.cli.main import main

__all__ = ["main"]
