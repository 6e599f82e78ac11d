"""``python -m plc_ctrl``: plcd (see plc_ctrl/plcd.py)."""

import sys

from plc_ctrl.plcd import main

sys.exit(main())
