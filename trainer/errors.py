"""User-facing errors of the `trainer` command line.

Kept out of `trainer/cli.py` so that `python -m trainer.cli` (what `torchrun -m trainer.cli` runs),
which imports the dispatcher a second time as `__main__`, still catches the same class the
subcommands raise."""


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""
