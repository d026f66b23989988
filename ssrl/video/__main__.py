"""``python -m ssrl.video RUN_DIR``: the same as ``ssrl video``."""

import sys

from ssrl.video.trial import main

sys.exit(main())
