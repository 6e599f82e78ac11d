"""``python -m plc_ctrl``: plcd (see plc_ctrl/shell/plcd.py)."""

import sys

from plc_ctrl.shell.plcd import main

sys.exit(main())
