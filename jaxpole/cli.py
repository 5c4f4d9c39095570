"""The ``jaxpole`` command line.

Each sub-command lives beside the code it drives and exposes ``register(subparsers)``;
this module only collects them, so ``jaxpole --help`` lists what is installed.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# sub-command name -> module providing register(subparsers)
_COMMANDS = {
    "identify": "jaxpole.sysid.cli",
    "evaluate": "jaxpole.evaluate_cli",
    "train": "jaxpole.rl.cli",
    "study": "jaxpole.experiments.cli",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxpole",
        description="Cart-pole study in JAX: identify, design, train, compare.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in _COMMANDS.values():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name and module_name.startswith(err.name):
                continue  # that part of jaxpole is not built yet
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from jaxpole.parallel import use_all_cpu_cores

    use_all_cpu_cores()
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
