"""``python -m rvegen``: the same as the ``rvegen`` command."""

import sys

from rvegen.cli import main

sys.exit(main())
