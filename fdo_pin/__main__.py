"""``python -m fdo_pin``: the ``fdo-pin`` command line."""

import sys

from .cli import main

sys.exit(main())
