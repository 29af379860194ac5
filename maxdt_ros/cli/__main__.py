"""``python -m maxdt_ros.cli``: the ``maxdt`` command."""

import sys

from . import main

sys.exit(main())
