"""The run directory of a 3D ramp (``drod ramp`` on a scenario with ``[rod] model = "3d"``).

Files in DIR, written as they are obtained:
  - ``equilibria.csv``: one row per accepted 3D equilibrium (drod.rod3d.ramp.RECORD3D_KEYS),
    appended and flushed as each is accepted;
  - ``jumps.json``: the events so far (kind, direction, alpha, bracket, eigenvalue, mirror, before,
    landing), rewritten at each event;
  - ``summary.json`` at the end; ``ramp.png`` and ``ramp.rrd`` by the figure and the recorder.
The caller claims and locks the directory before (drod.cli.outdir, as for a planar ramp), and
a fresh run first removes every file a drod ramp writes there (drod.ramp.output.OWNED_FILES and
OWNED_PATTERNS), and nothing else. A 3D run cannot be resumed yet (no checkpoint is written).
"""

from __future__ import annotations

import csv
import fnmatch
import json
import os
from pathlib import Path

from drod.ramp.output import OWNED_FILES, OWNED_PATTERNS
from drod.rod3d.ramp import RECORD3D_KEYS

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
    """Observer writing a 3D ramp's results into ``root`` (ValueError, one line, if it cannot)."""

    def __init__(self, root):
        self.root = Path(root)
        self.events: list[dict] = []
        self._csv = None
        # the caller claims and locks the directory first (drod.cli.outdir, as for a planar ramp)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"cannot create output directory {self.root}: {exc.strerror}") from None
        for p in self.root.iterdir():
            if p.is_file() and (p.name in OWNED_FILES or any(fnmatch.fnmatch(p.name, pat) for pat in OWNED_PATTERNS)):
                p.unlink()
        self.csv_path = self.root / "equilibria.csv"
        self._csv = self.csv_path.open("w", newline="")
        self._writer = csv.writer(self._csv)
        self._writer.writerow(RECORD3D_KEYS)
        self._csv.flush()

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
