"""``python -m mcstudy``: the same as the ``mcstudy`` console script."""

import sys

from .cli import main

sys.exit(main())
