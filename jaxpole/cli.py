"""The ``jaxpole`` command line, and what every sub-command shares: input checks
before any work, and one line on stderr (rc 2) for a user error.

Each sub-command lives beside the code it drives and exposes ``register(subparsers)``;
this module collects them, so ``jaxpole --help`` lists what is installed.

User errors. `main` runs the chosen sub-command and turns what a user can cause into
``jaxpole <command>: error: <one line>`` on stderr with exit status 2, no traceback:
`UsageError` and any ``ValueError`` (a bad option or config value; multi-line messages
are joined), ``OSError`` on a path (the path is named), a ``json.JSONDecodeError``
(the file is named), ``OverflowError`` (a huge number), a ``FloatingPointError`` (a
training run that diverged: the iteration, the loss and what to change), and XLA
running out of memory. Anything else is a bug and keeps its traceback (rc 1).
``--debug`` (anywhere on the line) or ``JAXPOLE_DEBUG=1`` prints the traceback of a
user error too, and the logs of the libraries underneath, which are otherwise
silenced (`quiet_library_logs`: stderr holds jaxpole's own lines). `run_reporting`
is that handling for any command line (``python -m jaxpole.rl.pair_cli`` uses it).
Argument errors of every parser are one line as well (`OneLineParser`), and integer
seeds (``--seed``, ``--seeds``, ``--key``) of every sub-command are checked to be
32-bit PRNG seeds before it runs (a larger one would wrap onto a smaller seed or
overflow).

Checks the sub-commands use before any work (each raises `UsageError` naming the
option, the value and what is allowed): argparse types `positive_int`, `even_int`,
`seed`, `finite_float`; `check_output_file`, `check_output_dir` (a probe file is
created and removed, so permissions are tested as they are, root included);
`check_memory` against `available_memory`.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import math
import os
import sys
import tempfile
import traceback

from jaxpole import memory
from jaxpole.files import nearest_existing
from jaxpole.memory import available_memory, format_bytes  # noqa: F401 (re-export)

# sub-command name -> module providing register(subparsers)
_COMMANDS = {
    "identify": "jaxpole.sysid.cli",
    "evaluate": "jaxpole.evaluate_cli",
    "train": "jaxpole.rl.cli",
    "study": "jaxpole.experiments.cli",
    "robustness": "jaxpole.experiments.robustness_cli",
}

SEED_MAX = 2**32 - 1  # jax.random.PRNGKey keeps 32 bits of a seed without x64
_SEED_OPTIONS = ("seed", "seeds", "key")


class UsageError(ValueError):
    """A bad input, with a message naming the option, the value and what is allowed."""


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (``prog: error: ...``,
    pointing to ``--help``) and exit status 2; sub-parsers inherit the class."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# ---------------------------------------------------------------------------------
# argparse types: a bad value is an argparse error naming the option
# ---------------------------------------------------------------------------------


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def positive_int(text: str) -> int:
    """argparse type: an int >= 1."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not allowed: must be an int >= 1")
    return value


def even_int(text: str) -> int:
    """argparse type: an even int >= 2 (batches split over two CPU devices)."""
    value = _int(text)
    if value < 2 or value % 2:
        raise argparse.ArgumentTypeError(
            f"{value} is not allowed: must be an even int >= 2"
        )
    return value


def seed(text: str) -> int:
    """argparse type: a PRNG seed, an int in ``[0, 2**32 - 1]``."""
    value = _int(text)
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(
            f"{value} is not allowed: a seed must be an int in [0, {SEED_MAX}]"
        )
    return value


def finite_float(low: float | None = None, high: float | None = None, *,
                 low_open: bool = False, unit: str = ""):
    """argparse type factory: a finite float in ``[low, high]`` (``(low, high]`` with
    ``low_open``); either bound may be None."""
    lo_br = "(" if low_open else "["
    allowed = (f"a finite number in {lo_br}{'-inf' if low is None else low}, "
               f"{'inf' if high is None else high}]{' ' + unit if unit else ''}")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a number; allowed: {allowed}") from None
        ok = math.isfinite(value)
        if ok and low is not None:
            ok = value > low if low_open else value >= low
        if ok and high is not None:
            ok = value <= high
        if not ok:
            raise argparse.ArgumentTypeError(f"{text} is not allowed: {allowed}")
        return value

    parse.__name__ = "number"
    return parse


# ---------------------------------------------------------------------------------
# checks before any work
# ---------------------------------------------------------------------------------


def _probe_writable(option: str, value: str, folder: str) -> None:
    if not os.path.isdir(folder):
        raise UsageError(
            f"{option} {value!r}: {folder!r} is not a directory; allowed: a path in a "
            "writable directory"
        )
    try:
        fd, probe = tempfile.mkstemp(prefix=".jaxpole-probe-", dir=folder)
    except OSError as err:
        raise UsageError(
            f"{option} {value!r}: cannot write in {folder!r} ({err.strerror}); "
            "allowed: a path in a writable directory"
        ) from None
    os.close(fd)
    os.remove(probe)


def check_output_file(option: str, path: str) -> None:
    """UsageError unless ``path`` can be written as a file (missing parent folders
    are fine when they can be created). Nothing is left behind."""
    if os.path.isdir(path):
        raise UsageError(
            f"{option} {path!r} is a directory; allowed: a file path, e.g. "
            f"{os.path.join(path, 'summary.json')!r}"
        )
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise UsageError(f"{option} {path!r} exists and is not writable")
    _probe_writable(option, path, nearest_existing(os.path.dirname(path) or "."))


def check_output_dir(option: str, path: str) -> None:
    """UsageError unless ``path`` is (or can be created as) a writable directory."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(
            f"{option} {path!r} is a file; allowed: a directory (existing or new)"
        )
    _probe_writable(option, path, nearest_existing(path))


def check_memory(option: str, value, needed: int, *, limit: int | None = None,
                 per_unit: int | None = None) -> None:
    """UsageError when ``needed`` bytes (an estimate for ``option value``) exceed
    ``limit`` (default `available_memory`); ``per_unit``: bytes per unit of
    ``value``, to say the largest value that fits."""
    limit = memory.available_memory() if limit is None else limit
    if needed <= limit:
        return
    hint = ""
    if per_unit:
        hint = f"; allowed: {option} <= {max(limit // per_unit, 0)} here"
    raise UsageError(
        f"{option} {value} needs about {format_bytes(needed)} of memory (estimate), "
        f"more than the {format_bytes(limit)} available{hint}"
    )


def _check_seeds(args) -> None:
    for name in _SEED_OPTIONS:
        value = getattr(args, name, None)
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            if isinstance(v, int) and not isinstance(v, bool) and not (
                    0 <= v <= SEED_MAX):
                raise UsageError(
                    f"--{name} {v} is not allowed: a seed must be an int in "
                    f"[0, {SEED_MAX}] (a 32-bit PRNG seed; a larger one would wrap "
                    "onto a smaller seed or overflow)"
                )


# ---------------------------------------------------------------------------------
# user errors -> one line
# ---------------------------------------------------------------------------------


def _json_file(err: json.JSONDecodeError, args) -> str | None:
    """The file a JSONDecodeError came from: ``json.load``'s file object, else the
    one existing file among the command's options."""
    tb = err.__traceback__
    while tb is not None:
        fp = tb.tb_frame.f_locals.get("fp")
        if tb.tb_frame.f_code.co_name == "load" and hasattr(fp, "name"):
            return str(fp.name)
        tb = tb.tb_next
    files = [v for v in vars(args).values()
             if isinstance(v, str) and os.path.isfile(v)]
    return files[0] if len(files) == 1 else None


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def describe_user_error(err: BaseException, args=None) -> str | None:
    """The one-line message for a user error, or None when ``err`` is a bug."""
    if isinstance(err, json.JSONDecodeError):
        where = _json_file(err, args) if args is not None else None
        name = f"{where}: " if where else ""
        return (f"{name}invalid JSON: {err.msg} at line {err.lineno} column "
                f"{err.colno}")
    if isinstance(err, OSError) and (err.filename is not None or err.strerror):
        names = [repr(f) for f in (err.filename, err.filename2) if f is not None]
        what = err.strerror or _one_line(err)
        return f"{what}: {' -> '.join(names)}" if names else what
    if isinstance(err, OverflowError):
        return (f"a number is too large ({_one_line(err)}); integer options such as "
                f"--seed must be in [0, {SEED_MAX}]")
    if isinstance(err, ValueError | FloatingPointError):  # FloatingPointError: a
        # training run that diverged (`jaxpole.rl.driver`: what to change)
        return _one_line(err) or type(err).__name__
    if "RESOURCE_EXHAUSTED" in str(err) or "Out of memory" in str(err):
        return (f"out of memory ({_one_line(err)[:200]}); use a smaller batch "
                "(e.g. --n) or a shorter run")
    return None


QUIET_LOGGERS = ("absl", "orbax", "asyncio")


def quiet_library_logs() -> None:
    """Keep a user's stderr to jaxpole's own lines: the loggers of the libraries
    underneath (`QUIET_LOGGERS`: orbax's and asyncio's tracebacks of a damaged
    checkpoint or a full disk, hundreds of lines) hear only CRITICAL records, and
    the storage layer's teardown errors after a failed save are not printed
    (`_quiet_unraisable`; the command meets the error itself where it waits for
    the save). The command lines call it unless ``--debug``."""
    import logging

    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        from absl import logging as absl_logging

        absl_logging.set_verbosity(absl_logging.FATAL)
    except ImportError:
        pass
    if not getattr(sys.unraisablehook, "jaxpole_quiet", False):
        sys.unraisablehook = _quiet_unraisable(sys.unraisablehook)


def _quiet_unraisable(previous):
    """``previous`` (``sys.unraisablehook``) but silent for the asyncio teardown
    errors that the C++ threads of orbax's storage layer report when a save failed
    (``RuntimeError: Event loop is closed``, one traceback per pending write)."""

    def hook(unraisable):
        value = unraisable.exc_value
        if isinstance(value, RuntimeError) and str(value) == "Event loop is closed":
            return
        previous(unraisable)

    hook.jaxpole_quiet = True
    return hook


def debug_requested(argv) -> bool:
    """``--debug`` on the command line (anywhere) or ``JAXPOLE_DEBUG`` set."""
    return "--debug" in argv or os.environ.get("JAXPOLE_DEBUG", "") not in ("", "0")


def run_reporting(prog: str, call, *, debug: bool = False, args=None) -> int:
    """``call()``'s exit status, a user error (`describe_user_error`) turned into
    ``<prog>: error: <one line>`` on stderr and exit status 2 (its traceback too
    with ``debug``); anything else is a bug and propagates. Without ``debug`` the
    libraries' logs are quiet (`quiet_library_logs`)."""
    if not debug:
        quiet_library_logs()
    try:
        return int(call() or 0)
    except Exception as err:  # noqa: BLE001 - sorted into user errors and bugs
        message = describe_user_error(err, args)
        if message is None:
            raise
        if debug:
            traceback.print_exc()
        else:
            _close_unrun_coroutines_at_exit()
        print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
        return 2


@functools.cache  # once per process
def _close_unrun_coroutines_at_exit() -> None:
    """At the interpreter's exit (`atexit`: after the command, before the final
    teardown), close every coroutine that was created and never started: the
    writes a failed orbax save leaves behind, which would each print
    ``RuntimeWarning: coroutine ... was never awaited`` in the teardown, where no
    warning filter reaches. Nothing still running in the process is touched
    before then; jaxpole has no coroutines of its own."""
    import atexit

    atexit.register(_close_unrun_coroutines)


def _close_unrun_coroutines() -> None:
    import gc
    import inspect

    for obj in gc.get_objects():
        if (inspect.iscoroutine(obj)
                and inspect.getcoroutinestate(obj) == inspect.CORO_CREATED):
            obj.close()


def build_parser() -> argparse.ArgumentParser:
    from jaxpole import __version__

    parser = OneLineParser(
        prog="jaxpole",
        description="Cart-pole study in JAX: identify, design, train, compare.",
    )
    parser.add_argument("--version", action="version",
                        version=f"jaxpole {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of a user error (also accepted "
                             "after the sub-command, or JAXPOLE_DEBUG=1)")
    # not dest="command": a sub-command may have an option of that name
    sub = parser.add_subparsers(dest="jaxpole_command", metavar="COMMAND")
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
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_requested(argv)
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2

    def call():
        _check_seeds(args)
        from jaxpole.cache import enable_compilation_cache

        enable_compilation_cache()
        return args.func(args)

    return run_reporting(f"jaxpole {args.jaxpole_command}", call, debug=debug,
                         args=args)


if __name__ == "__main__":
    sys.exit(main())
