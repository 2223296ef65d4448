"""`python -m wingdigitizer ...`: the same as the `wingdigitizer` command."""

import sys

from wingdigitizer.cli import main

if __name__ == "__main__":  # importing the module (e.g. walking the package) runs nothing
    sys.exit(main())
