"""``python -m tools`` runs the ``p3dx`` command."""

import sys

from tools.cli import main

sys.exit(main())
