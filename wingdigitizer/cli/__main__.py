"""`python -m wingdigitizer.cli ...`: the same as the `wingdigitizer` command."""

from wingdigitizer.cli.entry import console_main

if __name__ == "__main__":
    console_main()
