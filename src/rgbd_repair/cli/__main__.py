"""``python -m rgbd_repair.cli``: the command line (torchrun and the tests start it so)."""

import sys

from .main import main

sys.exit(main())
