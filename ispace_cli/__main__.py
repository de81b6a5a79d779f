"""``python -m ispace_cli``: the ``ispace`` command."""

import sys

from ispace_cli import main

sys.exit(main())
