"""``python -m sb3_raif.report``."""

import sys

from sb3_raif.report.cli import main

sys.exit(main())
