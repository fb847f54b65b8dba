"""``python -m gcs.cli``: the ``outrider`` command."""

import sys

from gcs.cli.main import main

sys.exit(main())
