"""``python -m maxdt_ros.ros.orchestrator CONFIG``: the orchestrator executable."""

import sys

from .command import main

sys.exit(main())
