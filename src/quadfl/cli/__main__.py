"""``python -m quadfl.cli``: the ``quadfl`` command."""

import sys

from quadfl.cli import main

sys.exit(main())
