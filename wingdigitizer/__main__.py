"""`python -m wingdigitizer ...`: the same as the `wingdigitizer` command."""

from wingdigitizer.cli.entry import console_main

if __name__ == "__main__":  # importing the module (e.g. walking the package) runs nothing
    console_main()
