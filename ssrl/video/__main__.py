"""``python -m ssrl.video RUN_DIR``: the same as ``ssrl video``."""

import sys

from ssrl.cli import main

sys.exit(main(["video", *sys.argv[1:]]))
