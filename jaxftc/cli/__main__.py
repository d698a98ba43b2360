"""``python -m jaxftc.cli``: the ``jaxftc`` command."""

import sys

from jaxftc.cli import main

sys.exit(main())
