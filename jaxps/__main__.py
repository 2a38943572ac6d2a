"""``python -m jaxps ...`` is the ``jaxps`` command."""

import sys

from jaxps.app.cli import main

sys.exit(main())
