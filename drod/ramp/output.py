"""The run directory of ``drod ramp``: results written as they are obtained, and resumed.

Files (all in DIR):
  - ``equilibria.csv``: one row per accepted equilibrium, appended and flushed as each is accepted;
  - ``checkpoint.npz``: the ramp's state after the last accepted equilibrium (edge angles, leg,
    step, jumps so far with their shapes, the run's totals so far, a fingerprint of the scenario
    and of every option that changes the numbers), replaced atomically after each row, so that
    an interrupted run can resume exactly where it stopped (``--resume``);
  - ``jumps.json``: the jumps found so far, rewritten at each jump and, at the end, with the
    reference comparison;
  - ``summary.json``: written at the end;
The directory itself (a file, read-only, in use by another run, holding another run's results) is
the caller's to guard before any work: ``drod ramp`` claims it with :func:`drod.cli.outdir.claim`
(``.drod.lock``, ``.drod-run.json``) before it constructs the RunDirectory.
The checkpoint also records the drod and Warp versions and drod's source digest that wrote it
(``versions``, drod.status.code_versions): a checkpoint
of other code is refused (one line), never resumed: its numbers need not be the ones this code
would compute, and a run restarted afresh always is.
Order of writes per equilibrium: the CSV row, then the checkpoint. A run interrupted between the
two leaves one row more than the checkpoint counts; resuming truncates the CSV to the checkpoint
and recomputes that row (the ramp is deterministic, so it is the same row).

A fresh run (not ``--resume``) removes every file drod writes into DIR (:data:`OWNED_FILES`,
:data:`OWNED_PATTERNS`: results, checkpoint, figure, recordings, their temporaries) and nothing
else, so no stale figure or recording of an earlier run survives next to the new results.
"""

from __future__ import annotations

import csv
import dataclasses
import fnmatch
import hashlib
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from drod.ramp.engine import RECORD_KEYS, Jump, RampState, Record

__all__ = ["RunDirectory", "scenario_fingerprint", "OWNED_FILES", "OWNED_PATTERNS", "LOCK_NAME", "safe_out_dir"]

# Every file drod ramp writes into its run directory (a fresh run removes these and only these).
OWNED_FILES = ("equilibria.csv", "checkpoint.npz", "checkpoint.tmp.npz", "jumps.json", "jumps.json.tmp",
               "summary.json", "summary.json.tmp", "ramp.png", "ramp.rrd", "recording_id.txt")
OWNED_PATTERNS = ("ramp-resumed-*.rrd", "*.rrd.optimized")
LOCK_NAME = ".drod.lock"  # the lock file drod.cli.outdir holds in a claimed directory

# totals a run carries through its checkpoint: the engine's RampState counters, cumulative from the
# start of the ramp and resumed from the checkpoint, so a resumed run counts what an uninterrupted
# one does
_TOTALS = ("relaxations", "iterations", "rejected_unstable")


def scenario_fingerprint(scenario_dict: dict, *, options: dict | None = None) -> str:
    """SHA-256 of the scenario's canonical JSON, minus its source path (moving the file is fine),
    and of ``options``: every command-line option and derived numerical parameter that changes
    the numbers (e.g. --richardson, which localises folds tenfold finer), so that --resume never
    continues a run made with other numerics."""
    d = {k: v for k, v in scenario_dict.items() if k != "source"}
    if options:
        d = {"scenario": d, "options": options}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=repr).encode()).hexdigest()


def safe_out_dir(base: str | Path, name: str) -> Path:
    """``base/name`` for a scenario name, refusing a name that is not one plain path component
    (absolute, '.', '..', a path separator or NUL): a fresh run deletes drod's files in its
    directory, so that must lie where the user expects, under ``base``. ValueError if not."""
    base = Path(base)
    if (not name or name in (".", "..") or any(c in name for c in "/\\\0") or Path(name).is_absolute()):
        raise ValueError(f"scenario name {name!r} cannot be used as a directory name under {base}/")
    return base / name


def _fmt(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    return v


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


def _os_reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


class RunDirectory:
    """Observer that writes a ramp's results into ``root`` (see the module docstring).

    With ``resume``, nothing is created or removed before the checkpoint has been read and
    matched; ValueError (one line) if it is missing, corrupt, of another run, or written by other
    code (``versions``, e.g. ``{"drod": "0.1.0", "warp": "1.20.1", "source": "34655c594756"}``, differ from the
    checkpoint's). ``totals``: the counts of the run up to the last checkpoint, carried across
    resumes. The caller guards the directory (locks it) before: see the module docstring."""

    def __init__(self, root, *, fingerprint: str, resume: bool = False, versions: dict | None = None):
        self.root = Path(root)
        self.fingerprint = fingerprint
        self.versions = dict(versions or {})
        self.csv_path = self.root / "equilibria.csv"
        self.ckpt_path = self.root / "checkpoint.npz"
        self.jumps_path = self.root / "jumps.json"
        self._csv = None
        self.resumed_state: RampState | None = None
        self.totals = {k: 0 for k in _TOTALS}  # counts up to the last checkpoint
        if resume:
            if not self.root.is_dir():
                raise ValueError(f"cannot resume: {self.root} is not a run directory (run without --resume first)")
            if not self.ckpt_path.is_file():
                raise ValueError(f"cannot resume: no checkpoint in {self.root} (run without --resume first)")
        else:
            self._make_root()
        try:
            if resume:
                self.resumed_state = self._load_checkpoint()
                self._truncate_csv(self.resumed_state.n_records)
            else:
                self._clear()
                with self.csv_path.open("w", newline="") as f:
                    csv.writer(f).writerow(RECORD_KEYS)
            self._csv = self.csv_path.open("a", newline="")
            self._writer = csv.writer(self._csv)
        except BaseException:
            self.close()
            raise

    # -- directory ---------------------------------------------------------------------------
    def _make_root(self) -> None:
        for parent in [self.root, *self.root.parents]:
            if parent.exists() and not parent.is_dir():
                raise ValueError(f"cannot use {self.root} as output directory: {parent} is a file, not a directory")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"cannot create output directory {self.root}: {_os_reason(exc)}") from None

    def _clear(self) -> None:
        for p in self.root.iterdir():
            if p.is_file() and (p.name in OWNED_FILES or any(fnmatch.fnmatchcase(p.name, g) for g in OWNED_PATTERNS)):
                p.unlink()

    # -- resume ------------------------------------------------------------------------------
    def _corrupt(self, why: str) -> ValueError:
        return ValueError(
            f"cannot resume: {self.ckpt_path} is not a readable drod checkpoint ({why}); "
            "run without --resume to start afresh"
        )

    def _load_checkpoint(self) -> RampState:
        try:
            with np.load(self.ckpt_path, allow_pickle=False) as z:
                if not isinstance(z, np.lib.npyio.NpzFile):
                    raise self._corrupt("not an .npz archive")
                arrays = {k: np.array(z[k]) for k in z.files}
        except ValueError as exc:
            if str(exc).startswith("cannot resume"):
                raise
            raise self._corrupt("corrupt or truncated") from None
        except (OSError, EOFError, zipfile.BadZipFile, KeyError, TypeError):
            raise self._corrupt("corrupt or truncated") from None
        for key in ("meta", "phi"):
            if key not in arrays:
                raise self._corrupt(f"missing {key!r}")
        try:
            meta = json.loads(str(arrays["meta"]))
        except (ValueError, TypeError):
            raise self._corrupt("its metadata is not JSON") from None
        if not isinstance(meta, dict):
            raise self._corrupt("its metadata is not a table")
        theirs = meta.get("versions")
        if theirs != self.versions:
            said = ", ".join(f"{k} {v}" for k, v in sorted(theirs.items())) if isinstance(theirs, dict) else \
                "a drod that recorded no versions"
            raise ValueError(
                f"cannot resume: {self.ckpt_path} was written by {said}, this is "
                f"{', '.join(f'{k} {v}' for k, v in sorted(self.versions.items()))}; its numbers may differ "
                "from this code's: run without --resume to start afresh")
        if meta.get("fingerprint") != self.fingerprint:
            raise ValueError(f"cannot resume: {self.root} holds a run of a different scenario (or different settings)")
        try:
            jumps = []
            for i, jd in enumerate(meta["jumps"]):
                j = Jump.from_dict(jd)
                b, a = arrays.get(f"jump{i}_before_phi"), arrays.get(f"jump{i}_after_phi")
                # the shapes matter: compare_jumps matches the landing state by its shape
                j = dataclasses.replace(
                    j,
                    before=j.before if b is None else dataclasses.replace(j.before, phi=b),
                    after=j.after if a is None else dataclasses.replace(j.after, phi=a),
                )
                jumps.append(j)
            state = RampState(
                leg=int(meta["leg"]), alpha=float(meta["alpha"]), phi=np.asarray(arrays["phi"], dtype=float),
                step=float(meta["step"]), n_records=int(meta["n_records"]),
                last_record=None if meta["last_record"] is None else Record.from_row(meta["last_record"]),
                jumps=jumps,
            )
            totals = meta.get("totals", {})
            self.totals = {k: int(totals.get(k, 0)) for k in _TOTALS}
            for k in _TOTALS:  # the engine's counters carry on from the checkpoint's
                setattr(state, k, self.totals[k])
        except (KeyError, TypeError, ValueError) as exc:
            raise self._corrupt(f"missing or bad entry {exc}") from None
        if state.phi.ndim != 1 or not np.all(np.isfinite(state.phi)) or state.n_records < 1:
            raise self._corrupt("bad state")
        return state

    def _truncate_csv(self, n_records: int) -> None:
        if not self.csv_path.is_file():
            raise ValueError(f"cannot resume: {self.csv_path} is missing")
        try:
            lines = self.csv_path.read_text().splitlines(keepends=True)
        except UnicodeDecodeError:
            raise ValueError(f"cannot resume: {self.csv_path} is not a drod CSV file") from None
        if len(lines) < n_records + 1:
            raise ValueError(f"cannot resume: {self.csv_path} holds fewer rows than its checkpoint")
        self.csv_path.write_text("".join(lines[: n_records + 1]))

    @property
    def finished(self) -> bool:
        return (self.root / "summary.json").is_file()

    # -- observer ----------------------------------------------------------------------------
    def on_equilibrium(self, record: Record, state: RampState) -> None:
        row = record.row()
        self._writer.writerow([_fmt(row[k]) for k in RECORD_KEYS])
        self._csv.flush()
        self._checkpoint(state)

    def on_jump(self, jump: Jump, state: RampState) -> None:
        _write_json(self.jumps_path, [j.to_dict() for j in state.jumps])

    def _checkpoint(self, state: RampState) -> None:
        self.totals = {k: int(getattr(state, k)) for k in _TOTALS}
        meta = {
            "fingerprint": self.fingerprint, "versions": self.versions, "leg": state.leg, "alpha": state.alpha, "step": state.step,
            "n_records": state.n_records,
            "last_record": None if state.last_record is None else state.last_record.row(),
            "jumps": [j.to_dict() for j in state.jumps],
            "totals": self.totals,
        }
        arrays = {"phi": np.asarray(state.phi, dtype=float), "meta": np.array(json.dumps(meta))}
        for i, j in enumerate(state.jumps):
            for side in ("before", "after"):
                phi = getattr(getattr(j, side), "phi", None)
                if phi is not None:
                    arrays[f"jump{i}_{side}_phi"] = np.asarray(phi, dtype=float)
        tmp = self.root / "checkpoint.tmp.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, self.ckpt_path)

    def run_totals(self, result) -> dict:
        """Totals of the whole run, every part before a resume included: relaxations, iterations
        and rejected_unstable, as an uninterrupted run counts them (the state's cumulative
        counters; a run that failed before its first equilibrium has only this part's)."""
        if result.state is not None:
            return {k: int(getattr(result.state, k)) for k in _TOTALS}
        return {k: int(getattr(result, k, 0) or 0) for k in _TOTALS}

    # -- end ---------------------------------------------------------------------------------
    def write_jumps(self, jumps: list[dict]) -> None:
        _write_json(self.jumps_path, jumps)

    def write_summary(self, summary: dict) -> None:
        _write_json(self.root / "summary.json", summary)

    def read_records(self) -> list[dict]:
        with self.csv_path.open(newline="") as f:
            return list(csv.DictReader(f))

    def close_records(self) -> None:
        """Close equilibria.csv."""
        if self._csv is not None:
            self._csv.close()
            self._csv = None

    def close(self) -> None:
        """Close equilibria.csv (idempotent)."""
        self.close_records()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
