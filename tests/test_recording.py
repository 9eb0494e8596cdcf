"""The rerun recording of a ramp, read back: its default blueprint, shapes hanging down in the
viewer's coordinates, a step timeline that never flips between branches, every snap as motion,
and one recording id per run (shared by a resumed run's parts, also after kill -9)."""

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from drod.cli import main
from helpers import interrupt_ramps, n2_recording_scenario
from drod.ramp.observers import RECORDING_ID_FILE, SnapParams

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

# A small n = 2 ramp past its fold pair and back: one snap each way (tests/helpers.py).
SCEN = n2_recording_scenario("rec-n2")


def _scenario(tmp_path: Path) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(SCEN)
    return p


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    out = tmp / "out"
    assert main(["ramp", str(_scenario(tmp)), "--out", str(out), "--quiet"]) == 0
    return out


def _rows(path: Path, entity: str) -> list[tuple[dict, dict]]:
    """(row, {timeline: value}) for every row of ``entity`` in the recording at ``path``."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        names = set(chunk.timeline_names)
        cols = {c: rb.column(c).to_pylist() for c in rb.schema.names}
        for i in range(rb.num_rows):
            out.append(({c: v[i] for c, v in cols.items() if c not in names}, {t: cols[t][i] for t in names}))
    return out


def _blueprint(path: Path) -> dict[str, list]:
    """Every blueprint column, by name, over all its entities: {column: [values]}."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    cols: dict[str, list] = {}
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        for c in rb.schema.names:
            if c not in chunk.timeline_names:  # the blueprint's own (nanosecond) time columns
                cols.setdefault(c, []).extend(rb.column(c).to_pylist())
    return cols


def _flat(values) -> list:
    out = []
    for v in values:
        out.extend(_flat(v) if isinstance(v, list) else [v])
    return out


def _views(path: Path) -> dict[str, dict]:
    """The blueprint's views: {view entity path: {"kind", "origin", "name", "bounds"}}."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    views: dict[str, dict] = {}
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        path_ = chunk.entity_path
        if not path_.startswith("/view/"):
            continue
        vid = "/".join(path_.split("/")[:3])
        v = views.setdefault(vid, {})
        for col, key in (("ViewBlueprint:class_identifier", "kind"), ("ViewBlueprint:space_origin", "origin"),
                         ("ViewBlueprint:display_name", "name"), ("VisualBounds2D:range", "bounds")):
            if col in rb.schema.names:
                v[key] = _flat(rb.column(col).to_pylist())[0]
    return views


def test_blueprint_is_the_default_layout(run):
    """The .rrd holds a blueprint store for drod's application: two 2D views (rod at /rod, the
    diagram), time series, the jump log, and the step timeline selected."""
    reader = RrdReader(run / "ramp.rrd")
    assert [b.application_id for b in reader.blueprints()] == ["drod"]
    cols = _blueprint(run / "ramp.rrd")
    views = list(_views(run / "ramp.rrd").values())
    kinds = [v["kind"] for v in views]
    assert kinds.count("2D") == 2 and "TimeSeries" in kinds and "TextLog" in kinds
    origins = {v["origin"] for v in views}
    assert {"/rod", "/events", "/scalars"} <= origins
    assert _flat(cols["TimePanelBlueprint:timeline"]) == ["step"]


def test_shapes_hang_down_in_view_coordinates(run):
    """Rerun's 2D views point y down: the logged tip has view y = -tip_y > 0 (the rod hangs below
    its clamp), and every node lies inside the rod view's visual bounds."""
    rows = list(csv.DictReader((run / "equilibria.csv").open()))
    shapes = sorted(_rows(run / "ramp.rrd", "/rod/shape"), key=lambda r: r[1]["step"])
    assert len(shapes) == len(rows)
    (rod_view,) = [v for v in _views(run / "ramp.rrd").values() if v.get("origin") == "/rod"]
    for (row, _), csv_row in zip(shapes, rows):
        pts = np.asarray(row["LineStrips2D:strips"][0])
        assert np.allclose(pts[0], 0.0)
        # the tip as logged against the csv's physical tip (y up): mirrored in y (positions are
        # stored as float32: 1e-6 L is ~10 of its ulps at |y| < 1)
        assert pts[-1, 1] == pytest.approx(-float(csv_row["tip_y"]), abs=1e-6)
        if float(csv_row["alpha"]) > 0:  # at alpha = 0 the rest circle closes at the clamp
            assert pts[-1, 1] > 0.0  # below the clamp on screen
    # the rod view's bounds hold every node of every shape
    (x0, x1), (y0, y1) = rod_view["bounds"]["x_range"], rod_view["bounds"]["y_range"]
    allpts = np.concatenate([np.asarray(r["LineStrips2D:strips"][0]) for r, _ in shapes])
    assert allpts[:, 0].min() >= x0 and allpts[:, 0].max() <= x1
    assert allpts[:, 1].min() >= y0 and allpts[:, 1].max() <= y1


def test_finished_recording_holds_each_step_once(run):
    """The file is streamed as the ramp goes (each step flushed on its own, see the kill -9 test)
    and left as written (no compaction at the end, which reloads the whole file): every step's
    shape is in it exactly once."""
    rows = list(csv.DictReader((run / "equilibria.csv").open()))
    steps = sorted(t["step"] for _, t in _rows(run / "ramp.rrd", "/rod/shape"))
    assert steps == list(range(len(rows)))


RSS_PROBE = """\
import json, sys
from pathlib import Path
from drod.ramp import RampParams, run_ramp
from drod.ramp.recorder import RerunRecorder

def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0

class Probe:
    rss = []
    def on_equilibrium(self, record, state): pass
    def on_jump(self, jump, state): Probe.rss.append(rss_mb())

path = [0.0] + [200.0, 140.0] * 10
rec = RerunRecorder(Path(sys.argv[1]), name="probe", n=2.0, load_path=path)
res = run_ramp(2.0, 24, RampParams(path=tuple(path), step=8.0), observers=[rec, Probe()])
rec.close()
print(json.dumps({"success": bool(res.success), "jumps": len(res.jumps), "rss": Probe.rss}))
"""


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads the resident set size from /proc")
def test_recorder_holds_no_history(tmp_path):
    """A 20-leg zig-zag through the fold pair (20 snaps, each with its own timeline): the
    recorder's memory stays flat from the 4th snap to the last. Holding what it wrote (rerun's
    footer manifest grows with chunks x timelines) made it grow by 124 MB over these 16 snaps,
    streaming by 2.6 MB (measured; a fresh process, so nothing else grows)."""
    script = tmp_path / "probe.py"
    script.write_text(RSS_PROBE)
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "probe.rrd")], capture_output=True, text=True,
                          timeout=600, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["success"] and out["jumps"] == 20
    rss = out["rss"]
    # 20 MB over 16 snaps: what a snap logs (60 frames of 25 nodes, ~0.1 MB) is far below it, as
    # is the allocator's noise (~3 MB here); history held grows by ~8 MB per snap at this point
    assert rss[-1] - rss[3] < 20.0, [round(r) for r in rss]


def test_scrubbing_the_step_timeline_never_flips_branches(run):
    """Consecutive steps differ by a load step's worth of shape, except at the jumps' landing
    steps; ordered by alpha instead (the old alpha timeline), the coexisting branches of the
    bistable window interleave and the shape flips back and forth."""
    jumps = json.loads((run / "jumps.json").read_text())
    shapes = sorted(_rows(run / "ramp.rrd", "/rod/shape"), key=lambda r: r[1]["step"])
    pts = [np.asarray(r["LineStrips2D:strips"][0]) for r, _ in shapes]
    # a load step (alpha <= 8) moves the nodes by < 0.05 L on this branch; a snap moves the tip by
    # ~0.15 L or more (a coil unwinds): 0.08 L separates them
    big = [k for k in range(1, len(pts)) if np.max(np.linalg.norm(pts[k] - pts[k - 1], axis=1)) > 0.08]
    assert big == [j["after"]["index"] for j in jumps]
    rows = list(csv.DictReader((run / "equilibria.csv").open()))
    order = np.argsort([float(r["alpha"]) for r in rows], kind="stable")
    flips = sum(np.max(np.linalg.norm(pts[b] - pts[a], axis=1)) > 0.08 for a, b in zip(order, order[1:]))
    assert flips > len(jumps)


def test_each_jump_has_its_frames(run):
    """Each jump k has a timeline snap{k} holding a few dozen frames of /rod/snap, from the
    fold-side state to the landing state (the tip angle going from one to the other)."""
    jumps = json.loads((run / "jumps.json").read_text())
    frames = _rows(run / "ramp.rrd", "/rod/snap")
    tips = _rows(run / "ramp.rrd", "/scalars/snap_tip_angle")
    assert len(jumps) == 2
    for k, j in enumerate(jumps, start=1):
        mine = sorted([r for r in frames if f"snap{k}" in r[1]], key=lambda r: r[1][f"snap{k}"])
        assert len(mine) == SnapParams().frames >= 30
        assert [r[1][f"snap{k}"] for r in mine] == list(range(len(mine)))
        first = np.asarray(mine[0][0]["LineStrips2D:strips"][0])
        last = np.asarray(mine[-1][0]["LineStrips2D:strips"][0])
        # float32 positions: see test_shapes_hang_down_in_view_coordinates
        assert -first[-1, 1] == pytest.approx(j["before"]["tip_y"], abs=1e-6)
        assert -last[-1, 1] == pytest.approx(j["after"]["tip_y"], abs=1e-6)
        t = [r[0]["Scalars:scalars"][0] for r in sorted([r for r in tips if f"snap{k}" in r[1]],
                                                          key=lambda r: r[1][f"snap{k}"])]
        assert t[0] == pytest.approx(j["before"]["tip_angle"], abs=1e-9)
        assert t[-1] == pytest.approx(j["after"]["tip_angle"], abs=1e-9)
        # motion, not two stills: the middle frames lie between (the tip angle changes by ~3 rad)
        between = [x for x in t[1:-1] if min(t[0], t[-1]) - 0.5 < x < max(t[0], t[-1]) + 0.5]
        assert len(between) >= len(t) // 2
    # each snap is announced in the jump log, on the step timeline, with its timeline's name
    texts = [r[0]["TextLog:text"][0] for r in _rows(run / "ramp.rrd", "/events/jumps")]
    assert [("snap1" in texts[0]), ("snap2" in texts[1])] == [True, True]
    # and at frame 0 of its own timeline, so the log is not empty while a snap plays
    for k in (1, 2):
        mine = [r[0]["TextLog:text"][0] for r in _rows(run / "ramp.rrd", "/events/snap") if r[1].get(f"snap{k}") == 0]
        assert len(mine) == 1 and mine[0] == texts[k - 1]


def _recording_ids(path: Path) -> list[str]:
    return [r.recording_id for r in RrdReader(path).recordings()]


def test_recording_ids_distinct_per_run_shared_by_a_resumed_run(tmp_path, run, monkeypatch):
    import drod.ramp as cmd  # drod ramp looks run_ramp up here at call time

    scen = _scenario(tmp_path)
    out = tmp_path / "out"
    n_rows = len(list(csv.DictReader((run / "equilibria.csv").open())))
    real, _ = interrupt_ramps(monkeypatch, 2 * n_rows // 3)  # past the up-jump
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 130
    monkeypatch.setattr(cmd, "run_ramp", real)
    assert main(["ramp", str(scen), "--out", str(out), "--resume", "--quiet"]) == 0
    (resumed,) = out.glob("ramp-resumed-*.rrd")
    first, second = _recording_ids(out / "ramp.rrd"), _recording_ids(resumed)
    assert first == second == [(out / RECORDING_ID_FILE).read_text().strip()]
    assert first != _recording_ids(run / "ramp.rrd")  # an unrelated run of the same scenario
    # together the two parts hold every step once
    steps = {t["step"] for p in (out / "ramp.rrd", resumed) for _, t in _rows(p, "/rod/shape")}
    assert steps == set(range(n_rows))


KILLER = """\
import os, signal, sys
import drod.ramp as cmd
from drod.cli import main

after = int(sys.argv[3])

class Kill:
    seen = 0
    def on_equilibrium(self, record, state):
        Kill.seen += 1
        if Kill.seen >= after:
            os.kill(os.getpid(), signal.SIGKILL)  # no cleanup of any kind: as kill -9
    def on_jump(self, jump, state):
        pass

real = cmd.run_ramp
cmd.run_ramp = lambda *a, observers=(), **k: real(*a, observers=list(observers) + [Kill()], **k)
main(["ramp", sys.argv[1], "--out", sys.argv[2], "--quiet"])
"""


def _scalar_values(paths, key: str) -> dict[int, set]:
    """{step: the set of values of /scalars/<key> there} over the recordings ``paths``."""
    got: dict[int, set] = {}
    for p in paths:
        for r, t in _rows(p, f"/scalars/{key}"):
            got.setdefault(t["step"], set()).add(r["Scalars:scalars"][0])
    return got


def test_killed_run_recording_holds_every_checkpointed_step(tmp_path):
    """kill -9 after 20 equilibria: the recording (no footer, never closed) reads back with every
    step the checkpoint counts (shape and leg), and what it shows of equilibria.csv's values (sent
    every 16 steps) up to the last block; resumed, the two parts together hold every step's
    scalars, equal to the CSV's, and its diagram dot and readout."""
    script = tmp_path / "killer.py"
    script.write_text(textwrap.dedent(KILLER))
    out = tmp_path / "out"
    env = dict(os.environ)
    scen = _scenario(tmp_path)
    proc = subprocess.run([sys.executable, str(script), str(scen), str(out), "20"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr
    with np.load(out / "checkpoint.npz") as z:
        n_records = json.loads(str(z["meta"]))["n_records"]
    assert n_records == 20
    steps = sorted(t["step"] for _, t in _rows(out / "ramp.rrd", "/rod/shape"))
    assert steps == list(range(n_records))
    assert sorted(_scalar_values([out / "ramp.rrd"], "leg")) == list(range(n_records))
    assert set(range(16 * (n_records // 16))) <= set(_scalar_values([out / "ramp.rrd"], "alpha"))
    assert main(["ramp", str(scen), "--out", str(out), "--resume", "--quiet"]) == 0
    rows = list(csv.DictReader((out / "equilibria.csv").open()))
    parts = [out / "ramp.rrd", *out.glob("ramp-resumed-*.rrd")]
    assert len(parts) == 2
    for key in ("alpha", "tip_angle", "iterations"):
        got = _scalar_values(parts, key)
        assert sorted(got) == list(range(len(rows)))
        # the CSV writes repr(float): the same double, sent twice or not
        assert all(got[k] == {float(rows[k][key])} for k in got), key
    for entity in ("/diagram/current", "/diagram/readout"):  # also queued as columns, also backfilled
        held = {t["step"] for p in parts for _, t in _rows(p, entity) if "step" in t}
        assert held == set(range(len(rows))), entity


def test_snap_params_validated():
    with pytest.raises(ValueError, match="frames"):
        SnapParams(frames=1)
    with pytest.raises(ValueError, match="dt_factor"):
        SnapParams(dt_factor=1.5)
