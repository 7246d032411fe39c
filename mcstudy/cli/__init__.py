"""The command line: ``mcstudy COMMAND ...``."""

import sys

try:
    from mcstudy.cli.main import main
except KeyboardInterrupt:          # Ctrl-C while the modules load: no traceback
    sys.stderr.write("mcstudy: interrupted while starting; nothing was written\n")
    raise SystemExit(130) from None

__all__ = ["main"]
