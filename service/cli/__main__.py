"""``python -m service.cli``: the ``holoplan`` command."""

import sys

from service.cli import main

sys.exit(main())
