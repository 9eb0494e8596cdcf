"""The output-directory guard of every ``drod`` command that writes: one check, before any work.

:func:`claim` is called by each command as soon as its arguments are validated and before it
computes anything. It refuses, with one ``ValueError`` line (``drod: error: ...``, exit 2):

* an ``--out`` that is a file, or lies under one;
* an ``--out`` that cannot be created or written (a read-only directory or file system): the
  lock file is the first file drod creates there, so a directory that cannot take it is refused
  before anything else is tried;
* an ``--out`` in use by another running drod: ``DIR/.drod.lock`` is held with ``fcntl.flock``
  (the holder's pid inside, for the message) for as long as the command runs. The kernel releases
  a flock when its process ends, however it ends, so a lock file left by a crash or kill -9 never
  blocks the next run (stale after a crash, without any clean-up);
* an ``--out`` holding another run's results: ``DIR/.drod-run.json`` (the run manifest: command
  and every argument that changes the results) is written when the directory is claimed; a run
  whose command or arguments differ from the manifest's, or a directory holding files the
  command writes but no manifest (an earlier drod's), is refused unless ``--force`` is given
  (or, for ``--resume``, the arguments match). Two scenarios with one ``name`` share ``out/<name>``:
  the second is refused here instead of deleting the first one's results, figure and recording.

The claim lasts until the command returns or raises (drod.cli.main runs it in
:func:`command_scope`) or the process ends; a directory the claim created and nothing was written into (a run
that failed before its first result) is removed again, lock and manifest with it. Only the standard library is imported here, so a refusal costs the
interpreter's start and the command's argument checks, nothing more.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import fnmatch
import json
import os
from pathlib import Path

__all__ = ["LOCK_NAME", "MANIFEST_NAME", "Claim", "claim", "release_all", "command_scope", "add_force_flag", "run_arguments"]

LOCK_NAME = ".drod.lock"
MANIFEST_NAME = ".drod-run.json"
_MANIFEST_VERSION = 1

_held: list["Claim"] = []  # claims of this process, released by release_all()


def add_force_flag(parser) -> None:
    """The ``--force`` flag every writing command takes (same words everywhere)."""
    parser.add_argument("--force", action="store_true",
                        help="write into --out even if it holds another run's results (they are replaced)")


def run_arguments(args, *, exclude=()) -> dict:
    """The arguments of an argparse namespace that go into the run manifest: every public one
    except ``exclude`` and those that never change the results (--out, --force, --resume,
    --quiet). Values are kept as given (strings of the command line, numbers, booleans)."""
    skip = {"out", "force", "resume", "quiet", "command", *exclude}
    return {k: v for k, v in sorted(vars(args).items()) if not k.startswith("_") and k not in skip}


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


class Claim:
    """A held output directory: ``path``, the lock's file descriptor; :meth:`release` (idempotent)."""

    def __init__(self, path: Path, fd: int, *, created: bool = False):
        self.path, self._fd, self._created = path, fd, created

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.ftruncate(self._fd, 0)  # no pid: nobody holds it
        except OSError:
            pass
        if self._created:  # a directory this claim made and nothing was written into: leave no trace
            try:
                if {p.name for p in self.path.iterdir()} <= {LOCK_NAME, MANIFEST_NAME}:
                    for name in (MANIFEST_NAME, LOCK_NAME):
                        (self.path / name).unlink(missing_ok=True)
                    self.path.rmdir()
            except OSError:  # something appeared meanwhile: keep it
                pass
        try:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
        finally:
            os.close(self._fd)
            self._fd = None
        if self in _held:
            _held.remove(self)

    def record(self, *, command: str, arguments: dict, owned=(), force: bool = False, resume: bool = False,
               describe: str | None = None) -> None:
        """Check the directory's run manifest against ``arguments`` and write ours (see
        :func:`claim`); ValueError (one line) if it holds another run's results. The claim stays
        held either way (released when the command ends)."""
        _record(self, command=command, arguments=arguments, owned=owned, force=force, resume=resume,
                describe=describe)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def release_all(*, keep=()) -> None:
    """Release every claim this process holds except those in ``keep``."""
    for c in list(_held):
        if c not in keep:
            c.release()


@contextlib.contextmanager
def command_scope():
    """The claims made inside the block are released when it ends, however it ends (drod.cli.main
    runs each command in one; claims held before, e.g. by a caller in the same process, stay)."""
    before = list(_held)
    try:
        yield
    finally:
        release_all(keep=before)


def _check_not_a_file(out: Path) -> None:
    for p in [out, *out.parents]:
        if p.exists() and not p.is_dir():
            what = "it is a file" if p == out else f"{p} is a file"
            raise ValueError(f"cannot use {out} as output directory: {what}, not a directory")


def _lock(out: Path) -> int:
    try:
        fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise ValueError(f"cannot write to output directory {out}: {_reason(exc)}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        holder = ""
        try:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
        except OSError:
            pass
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            who = f" (pid {holder})" if holder else ""
            raise ValueError(f"{out} is in use by another drod run{who}; wait for it to finish or choose "
                             "another --out") from None
        raise ValueError(f"cannot lock output directory {out}: {_reason(exc)}") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except OSError as exc:
        os.close(fd)
        raise ValueError(f"cannot write to output directory {out}: {_reason(exc)}") from None
    return fd


def _read_manifest(out: Path) -> dict | None:
    p = out / MANIFEST_NAME
    if not p.is_file():
        return None
    try:
        d = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return {}  # unreadable: another run's, of unknown arguments
    return d if isinstance(d, dict) else {}


def _holds_results(out: Path, owned) -> list[str]:
    names = []
    for p in out.iterdir():
        if p.name in (LOCK_NAME, MANIFEST_NAME):
            continue
        if any(fnmatch.fnmatchcase(p.name, g) for g in owned):
            names.append(p.name)
    return sorted(names)


def claim(out, *, command: str, arguments: dict | None, owned=(), force: bool = False, resume: bool = False,
          describe: str | None = None) -> Claim:
    """Claim ``out`` for ``drod <command>`` with ``arguments`` (JSON-able: what changes the
    results) before any work; ValueError (one line) if it cannot be used, see the module docstring.

    ``owned``: glob patterns of the files the command writes into ``out`` (a directory holding
    some of them but no manifest holds an earlier run's results). ``resume``: the command
    continues a run in ``out``, which must then exist and hold a manifest with these arguments.
    ``describe``: how the refusal names this run's arguments (default: the command).
    ``arguments`` None: only the directory itself is checked and locked, the manifest is left to
    :meth:`Claim.record` once the arguments are known (drod ramp: after reading its scenario)."""
    out = Path(out)
    _check_not_a_file(out)
    if resume and not out.is_dir():
        raise ValueError(f"cannot resume: {out} is not a run directory (run without --resume first)")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create output directory {out}: {_reason(exc)}") from None
    try:
        fd = _lock(out)
    except ValueError:
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    c = Claim(out, fd, created=created)
    _held.append(c)
    if arguments is not None:
        try:
            c.record(command=command, arguments=arguments, owned=owned, force=force, resume=resume, describe=describe)
        except BaseException:
            c.release()
            raise
    return c


def _record(c: Claim, *, command, arguments, owned, force, resume, describe) -> None:
    """The manifest check and write of :func:`claim` (ValueError if another run's results are there)."""
    out = c.path
    try:
        mine = {"command": command, "arguments": json.loads(json.dumps(arguments, default=repr))}
        theirs = _read_manifest(out)
        what = describe or f"drod {command}"
        if theirs is None:
            left = _holds_results(out, owned)
            if left and not force:
                raise ValueError(
                    f"{out} holds results of an earlier drod run with no run manifest ({', '.join(left[:3])}"
                    f"{', ...' if len(left) > 3 else ''}); --force replaces them, or choose another --out")
            if resume and not force:
                raise ValueError(f"cannot resume: {out} has no run manifest (run without --resume first)")
        elif {k: theirs.get(k) for k in ("command", "arguments")} != mine and not force:
            other = theirs.get("command")
            if resume:
                raise ValueError(f"cannot resume: {out} holds a run with different arguments "
                                 f"({'drod ' + other if other else 'unreadable manifest'}); run without --resume")
            same = other == command
            raise ValueError(
                f"{out} holds the results of a different run ({'drod ' + other if other else 'unreadable manifest'}"
                f"{' with other arguments' if same else ''}); --force replaces them, or choose another --out"
                + (" (two scenarios with one name share out/<name>)" if command == "ramp" and same else ""))
        try:
            from drod import __version__
        except Exception:  # informative only
            __version__ = None
        tmp = out / (MANIFEST_NAME + ".tmp")
        tmp.write_text(json.dumps({**mine, "manifest": _MANIFEST_VERSION, "drod": __version__,
                                   "what": what}, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, out / MANIFEST_NAME)
    except OSError as exc:
        raise ValueError(f"cannot write to output directory {out}: {_reason(exc)}") from None
