"""`python -m wingdigitizer ...`: the same as the `wingdigitizer` command."""

import sys

from wingdigitizer.cli import main

sys.exit(main())
