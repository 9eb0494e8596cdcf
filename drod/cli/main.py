"""The ``drod`` command line: ``drod continue``, ``drod relax``, ``drod ramp``, ``drod fit``, ``drod folds``.

Each subcommand lives in its own ``drod/cli/<command>.py`` module exposing ``add_arguments(parser)`` and
``run(args) -> int``; they are imported lazily so that ``drod --help`` stays fast.

Each command that writes claims its output directory before any work (drod.cli.outdir: refused
when it is a file, read-only, in use by another drod, or holds another run's results without
--force); the claim is released when the command ends (:func:`drod.cli.outdir.command_scope`).
What cannot finish is refused up front (drod.cli.limits).

Bad input (a ``ValueError`` raised anywhere while validating arguments or scenarios) is reported as
one line ``drod: error: ...`` with exit status 2, never as a traceback; a solver that could not
produce its answer (``drod.status.NumericalFailure``) as one line ``drod: ...`` with exit status 1; so is a file-system error
(``OSError``: a full disk, a vanished directory) with exit status 1. Output into a closed pipe
(``drod relax ... | head -3``) ends the command quietly with status 141 (128 + SIGPIPE), as Unix
tools do. Any other exception is a bug: one line ``drod: internal error: ...`` and exit status 70
(EX_SOFTWARE); ``DROD_TRACEBACK=1`` re-raises it with its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import time

from drod.status import NumericalFailure

# subcommand name -> (module, one-line help)
_COMMANDS = {
    "continue": ("drod.cli.continue_", "reference branch by pseudo-arclength continuation, with its folds"),
    "relax": ("drod.cli.relax", "one discrete-elastic-rod equilibrium by dynamic relaxation"),
    "ramp": ("drod.cli.ramp", "quasi-static load ramp of a scenario: jumps at folds, rerun log, figures"),
    "fit": ("drod.cli.fit", "fit a photographed (or digitised) filament: alpha, its stable state, Young's modulus"),
    "folds": ("drod.cli.folds", "the fold map over the winding number n: folds, cusps, multistable regions"),
    "fit-series": ("drod.cli.fit_series", "fit a series of photos of one material: one Young's modulus, a consistency test"),
}


def number_arg(text, flag: str, *, allow_zero: bool = False) -> float | None:
    """A command-line number ``text`` for ``flag``: finite and > 0 (>= 0 with ``allow_zero``);
    None stays None (an option not given). ValueError names the flag (one line, exit 2)."""
    if text is None:
        return None
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{flag} must be a number, got {text!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{flag} must be a finite number {'>=' if allow_zero else '>'} 0, got {text!r}")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own errors: one line, exit 2
        self.exit(2, f"drod: error: {message}\n")


def _build_parser() -> argparse.ArgumentParser:
    from drod import __version__

    parser = _Parser(prog="drod", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"drod {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            p.set_defaults(_missing=name)
            continue
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _process_age() -> float:
    """Wall seconds since this process started (Linux's /proc: the interpreter's start and the
    imports before main() included); 0 where that cannot be read."""
    try:
        with open("/proc/self/stat") as fh:
            start_ticks = float(fh.read().rsplit(")", 1)[1].split()[19])  # field 22, starttime
        with open("/proc/uptime") as fh:
            uptime = float(fh.read().split()[0])
        return max(uptime - start_ticks / os.sysconf("SC_CLK_TCK"), 0.0)
    except (OSError, ValueError, IndexError):
        return 0.0


def main(argv: list[str] | None = None) -> int:
    # when the command is the process (the console script, python -m drod: argv from sys.argv),
    # a command's printed time counts from the process's start; called with argv (the tests, a
    # script), from here
    started = time.perf_counter() - (_process_age() if argv is None else 0.0)
    parser = _build_parser()
    args = parser.parse_args(argv)
    args._started = started
    if args.command is None:
        parser.print_help()
        return 2
    if getattr(args, "_missing", None):
        print(f"drod: error: '{args._missing}' is not available in this build", file=sys.stderr)
        return 2
    from drod.cli import outdir

    try:
        with outdir.command_scope():  # the output directory's lock (drod.cli.outdir), however it ends
            rc = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return rc
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except NumericalFailure as exc:  # a solver failure, not bad input (it is also a ValueError: first)
        print(f"drod: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"drod: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"drod: error: {exc.strerror or type(exc).__name__}{where}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("drod: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, not bad input: one line (set DROD_TRACEBACK=1 for the traceback)
        if os.environ.get("DROD_TRACEBACK"):
            raise
        print(f"drod: internal error: {type(exc).__name__}: {exc} (a bug: please report it; "
              "DROD_TRACEBACK=1 shows the traceback)", file=sys.stderr)
        return 70  # EX_SOFTWARE (sysexits.h)


def _silence_stdout() -> None:
    """After EPIPE: point stdout at /dev/null so that the interpreter's final flush does not raise
    again (the recipe of the Python docs, signal module, 'Note on SIGPIPE')."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # not a real file (captured in tests)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
