"""The run directory of ``drod ramp``: results written as they are obtained, and resumed.

Files (all in DIR):
  - ``equilibria.csv``: one row per accepted equilibrium, appended and flushed as each is accepted;
  - ``checkpoint.npz``: the ramp's state after the last accepted equilibrium (edge angles, leg,
    step, jumps so far, a fingerprint of the scenario), replaced atomically after each row, so that
    an interrupted run can resume exactly where it stopped (``--resume``);
  - ``jumps.json``: the jumps found so far, rewritten at each jump and, at the end, with the
    reference comparison;
  - ``summary.json``: written at the end.
Order of writes per equilibrium: the CSV row, then the checkpoint. A run interrupted between the
two leaves one row more than the checkpoint counts; resuming truncates the CSV to the checkpoint
and recomputes that row (the ramp is deterministic, so it is the same row).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from drod.ramp.engine import RECORD_KEYS, Jump, RampState, Record

__all__ = ["RunDirectory", "scenario_fingerprint"]


def scenario_fingerprint(scenario_dict: dict) -> str:
    """SHA-256 of the scenario's canonical JSON, minus its source path (moving the file is fine)."""
    d = {k: v for k, v in scenario_dict.items() if k != "source"}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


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


class RunDirectory:
    """Observer that writes a ramp's results into ``root`` (see the module docstring)."""

    def __init__(self, root, *, fingerprint: str, resume: bool = False):
        self.root = Path(root)
        self.fingerprint = fingerprint
        self.csv_path = self.root / "equilibria.csv"
        self.ckpt_path = self.root / "checkpoint.npz"
        self.jumps_path = self.root / "jumps.json"
        self.root.mkdir(parents=True, exist_ok=True)
        self.resumed_state: RampState | None = None
        if resume:
            self.resumed_state = self._load_checkpoint()
            self._truncate_csv(self.resumed_state.n_records)
        else:
            for p in (self.csv_path, self.ckpt_path, self.jumps_path, self.root / "summary.json"):
                if p.exists():
                    p.unlink()
            with self.csv_path.open("w", newline="") as f:
                csv.writer(f).writerow(RECORD_KEYS)
        self._csv = self.csv_path.open("a", newline="")
        self._writer = csv.writer(self._csv)

    # -- resume ------------------------------------------------------------------------------
    def _load_checkpoint(self) -> RampState:
        if not self.ckpt_path.is_file():
            raise ValueError(f"cannot resume: no checkpoint in {self.root} (run without --resume first)")
        with np.load(self.ckpt_path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            phi = np.array(z["phi"])
        if meta.get("fingerprint") != self.fingerprint:
            raise ValueError(f"cannot resume: {self.root} holds a run of a different scenario (or different settings)")
        return RampState(
            leg=int(meta["leg"]), alpha=float(meta["alpha"]), phi=phi, step=float(meta["step"]),
            n_records=int(meta["n_records"]),
            last_record=None if meta["last_record"] is None else Record.from_row(meta["last_record"]),
            jumps=[Jump.from_dict(j) for j in meta["jumps"]],
        )

    def _truncate_csv(self, n_records: int) -> None:
        if not self.csv_path.is_file():
            raise ValueError(f"cannot resume: {self.csv_path} is missing")
        lines = self.csv_path.read_text().splitlines(keepends=True)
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
        meta = {
            "fingerprint": self.fingerprint, "leg": state.leg, "alpha": state.alpha, "step": state.step,
            "n_records": state.n_records,
            "last_record": None if state.last_record is None else state.last_record.row(),
            "jumps": [j.to_dict() for j in state.jumps],
        }
        tmp = self.root / "checkpoint.tmp.npz"
        np.savez(tmp, phi=np.asarray(state.phi, dtype=float), meta=np.array(json.dumps(meta)))
        os.replace(tmp, self.ckpt_path)

    # -- end ---------------------------------------------------------------------------------
    def write_jumps(self, jumps: list[dict]) -> None:
        _write_json(self.jumps_path, jumps)

    def write_summary(self, summary: dict) -> None:
        _write_json(self.root / "summary.json", summary)

    def read_records(self) -> list[dict]:
        with self.csv_path.open(newline="") as f:
            return list(csv.DictReader(f))

    def close(self) -> None:
        self._csv.close()
