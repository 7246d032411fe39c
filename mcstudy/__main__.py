"""``python -m mcstudy``: the same as the ``mcstudy`` console script."""

import sys

from mcstudy.cli.main import console

sys.exit(console())
