"""`python -m wingdigitizer.cli ...`: the same as the `wingdigitizer` command."""

import sys

from wingdigitizer.cli.entry import main

if __name__ == "__main__":
    sys.exit(main())
