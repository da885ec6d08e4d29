"""`trainer` console script: predict, fit, eval, export and import (trainer/commands/).

Each subcommand module exposes `add_parser(subparsers)` and `run(args) -> int`; they are imported
lazily so `trainer --help` stays fast and one broken subcommand cannot break the others.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from trainer.errors import CLIError

SUBCOMMANDS = {
    "predict": "trainer.commands.predict",
    "fit": "trainer.commands.fit",
    "eval": "trainer.commands.eval",
    "export": "trainer.commands.export",
    "import": "trainer.commands.import_data",
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="trainer", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    wanted = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    for name, modname in SUBCOMMANDS.items():
        if wanted is not None and name != wanted:
            sub.add_parser(name)
            continue
        mod = importlib.import_module(modname)
        mod.add_parser(sub)
    args = parser.parse_args(argv)
    mod = importlib.import_module(SUBCOMMANDS[args.command])
    try:
        return int(mod.run(args) or 0)
    except CLIError as e:
        print(f"trainer {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
