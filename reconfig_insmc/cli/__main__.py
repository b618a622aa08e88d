"""``python -m reconfig_insmc.cli``: the same as the ``reconfig-insmc`` command."""

import sys

from reconfig_insmc.cli import main

sys.exit(main())
