"""The run directory of a 3D ramp (``drod ramp`` on a scenario with ``[rod] model = "3d"``).

Files in DIR, written as they are obtained:
  - ``equilibria.csv``: one row per accepted 3D equilibrium (drod.rod3d.ramp.RECORD3D_KEYS),
    appended and flushed as each is accepted;
  - ``jumps.json``: the events so far (kind, direction, alpha, bracket, eigenvalue, mirror, before,
    landing), rewritten at each event;
  - ``checkpoint.npz``: the ramp's loop state after the last accepted equilibrium
    (drod.rod3d.ramp.Ramp3DState: its frames, branch tangent, the previous tangent, leg, step and
    counts), with the scenario's fingerprint and the drod and Warp versions that wrote it;
  - ``summary.json`` at the end; ``ramp.png`` and ``ramp.rrd`` by the figure and the recorder.
The caller claims and locks the directory before (drod.cli.outdir, as for a planar ramp), and
a fresh run first removes every file a drod ramp writes there (drod.ramp.output.OWNED_FILES and
OWNED_PATTERNS), and nothing else. ``resume``: nothing is removed; the checkpoint is read and
matched (fingerprint, versions), equilibria.csv truncated to its count (a run interrupted between
a row and its checkpoint wrote one row more) and the events of jumps.json to theirs; the ramp then
continues from the checkpoint's state exactly as the uninterrupted run would.
"""

from __future__ import annotations

import csv
import fnmatch
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from drod.ramp.output import OWNED_FILES, OWNED_PATTERNS
from drod.rod3d.ramp import RECORD3D_KEYS, Ramp3DState, record_from_row

__all__ = ["RunDirectory3D"]


def _fmt(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return v


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


class RunDirectory3D:
    """Observer writing a 3D ramp's results into ``root`` (ValueError, one line, if it cannot, or
    if ``resume`` finds no matching checkpoint). ``fingerprint``: the scenario's (and every option
    that changes the numbers); ``versions``: the code's (drod, Warp), both stored in and checked
    against the checkpoint; ``resumed_state`` the state to resume from (None for a fresh run)."""

    def __init__(self, root, *, fingerprint: str | None = None, resume: bool = False, versions: dict | None = None):
        self.root = Path(root)
        self.fingerprint = fingerprint
        self.versions = dict(versions or {})
        self.events: list[dict] = []
        self.resumed_state: Ramp3DState | None = None
        self._resume_meta: dict | None = None
        self._csv = None
        self.csv_path = self.root / "equilibria.csv"
        self.ckpt_path = self.root / "checkpoint.npz"
        if resume:
            if not self.ckpt_path.is_file():
                raise ValueError(f"cannot resume: no checkpoint in {self.root} (run without --resume first)")
            self._resume_meta = self._read_checkpoint()
            n = int(self._resume_meta["n_records"])
            lines = self.csv_path.read_text().splitlines(keepends=True) if self.csv_path.is_file() else []
            if len(lines) < n + 1:
                raise ValueError(f"cannot resume: {self.csv_path} holds fewer rows than its checkpoint")
            self.csv_path.write_text("".join(lines[: n + 1]))
            jp = self.root / "jumps.json"
            try:
                events = json.loads(jp.read_text()) if jp.is_file() else []
            except (ValueError, UnicodeDecodeError):
                raise ValueError(f"cannot resume: {jp} is not a drod jumps file") from None
            ne = int(self._resume_meta["n_events"])
            if not isinstance(events, list) or len(events) < ne:
                raise ValueError(f"cannot resume: {jp} holds fewer events than its checkpoint")
            self.events = events[:ne]
            self._csv = self.csv_path.open("a", newline="")
            self._writer = csv.writer(self._csv)
            return
        # the caller claims and locks the directory first (drod.cli.outdir, as for a planar ramp)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"cannot create output directory {self.root}: {exc.strerror}") from None
        for p in self.root.iterdir():
            if p.is_file() and (p.name in OWNED_FILES or any(fnmatch.fnmatch(p.name, pat) for pat in OWNED_PATTERNS)):
                p.unlink()
        self._csv = self.csv_path.open("w", newline="")
        self._writer = csv.writer(self._csv)
        self._writer.writerow(RECORD3D_KEYS)
        self._csv.flush()

    # -- checkpoint ---------------------------------------------------------------------------
    def _corrupt(self, why: str) -> ValueError:
        return ValueError(f"cannot resume: {self.ckpt_path} is not a readable drod 3D checkpoint ({why}); "
                          "run without --resume to start afresh")

    def _read_checkpoint(self) -> dict:
        try:
            with np.load(self.ckpt_path, allow_pickle=False) as z:
                arrays = {k: np.array(z[k]) for k in z.files}
            meta = json.loads(str(arrays["meta"]))
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, KeyError, TypeError, AttributeError):
            raise self._corrupt("corrupt, truncated or not a 3D ramp's") from None
        if not isinstance(meta, dict) or meta.get("model") != "3d" or "quats" not in arrays:
            raise self._corrupt("not a 3D ramp's")
        if meta.get("versions") != self.versions:
            raise ValueError(f"cannot resume: {self.ckpt_path} was written by another drod or Warp version "
                             f"({meta.get('versions')}, this is {self.versions}): run without --resume to start afresh")
        if meta.get("fingerprint") != self.fingerprint:
            raise ValueError(f"cannot resume: {self.root} holds a run of a different scenario (or different settings)")
        meta["_arrays"] = arrays
        return meta

    def resume_state(self, model) -> Ramp3DState | None:
        """The checkpoint's state for ``model`` (None for a fresh run); ValueError if it is bad."""
        meta = self._resume_meta
        if meta is None:
            return None
        a = meta["_arrays"]
        try:
            rec = record_from_row(meta["record"], a["quats"], model)
            tangent = a["tangent"] if meta["has_tangent"] else None
            prev = (float(meta["prev_alpha"]), a["prev_tangent"]) if meta["prev_alpha"] is not None else None
            self.resumed_state = Ramp3DState(
                leg=int(meta["leg"]), step=float(meta["step"]), record=rec, tangent=tangent, prev=prev,
                n_records=int(meta["n_records"]), n_events=int(meta["n_events"]),
                relaxations=int(meta["relaxations"]), iterations=int(meta["iterations"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise self._corrupt(f"bad entry {exc}") from None
        return self.resumed_state

    def on_state(self, state: Ramp3DState, model) -> None:
        meta = {"model": "3d", "fingerprint": self.fingerprint, "versions": self.versions, "leg": state.leg,
                "step": state.step, "record": state.record.row(), "has_tangent": state.tangent is not None,
                "prev_alpha": None if state.prev is None or state.prev[1] is None else float(state.prev[0]),
                "n_records": state.n_records, "n_events": state.n_events, "relaxations": state.relaxations,
                "iterations": state.iterations}
        arrays = {"meta": np.array(json.dumps(meta)), "quats": np.asarray(state.record.quats, dtype=float),
                  "tangent": np.asarray(state.tangent if state.tangent is not None else [], dtype=float),
                  "prev_tangent": np.asarray(state.prev[1] if meta["prev_alpha"] is not None else [], dtype=float)}
        tmp = self.root / "checkpoint.tmp.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, self.ckpt_path)

    @property
    def finished(self) -> bool:
        return (self.root / "summary.json").is_file()

    def read_rows(self) -> list[dict]:
        with self.csv_path.open(newline="") as f:
            return list(csv.DictReader(f))

    def on_equilibrium(self, record, model) -> None:
        row = record.row()
        self._writer.writerow([_fmt(row[k]) for k in RECORD3D_KEYS])
        self._csv.flush()

    def on_jump(self, event, model) -> None:
        self.events.append(event.to_dict())
        self.write_jumps(self.events)

    def write_jumps(self, jumps: list) -> None:
        _write_json(self.root / "jumps.json", jumps)

    def write_summary(self, summary: dict) -> None:
        _write_json(self.root / "summary.json", summary)

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None
