"""The command line: ``mcstudy COMMAND ...``."""

from mcstudy.cli.main import main

__all__ = ["main"]
