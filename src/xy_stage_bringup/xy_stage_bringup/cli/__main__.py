"""``python -m xy_stage_bringup.cli``: the same as ``xystage``."""
import sys

from xy_stage_bringup.cli import main

sys.exit(main())
