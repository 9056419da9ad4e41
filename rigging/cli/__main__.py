"""``python -m ema_rig.rigging.cli``: the ``ema-rig`` command."""

import sys

from . import main

sys.exit(main())
