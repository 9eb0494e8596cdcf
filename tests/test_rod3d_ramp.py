"""3D ramps (drod.rod3d.ramp), their scenario keys, run directory and the self-contact distance."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from drod.cli.main import main
from drod.ramp.scenario import load_scenario, parse_scenario
from drod.rod3d import contact
from drod.rod3d.onset import out_of_plane_onset
from drod.rod3d.ramp import Ramp3DParams, run_ramp3d

GOOD = {"name": "t", "rod": {"n": 2, "segments": 40}, "load": {"path": [0.0, 10.0], "step": 1.0}}


# ----------------------------------------------------------------------------- scenario keys
def test_model_keys_parse_and_default():
    sc = parse_scenario(GOOD)
    assert sc.rod.model == "planar" and sc.rod.poisson == 0.35 and sc.rod.diameter is None
    # a planar scenario's dictionary (summary.json, the resume fingerprint) has none of the new keys
    assert set(sc.to_dict()["rod"]) == {"n", "segments", "allow_coarse"}
    d = {**GOOD, "rod": {**GOOD["rod"], "model": "3d", "poisson": 0.0, "diameter": 0.01}}
    sc = parse_scenario(d)
    assert (sc.rod.model, sc.rod.poisson, sc.rod.diameter) == ("3d", 0.0, 0.01)
    assert sc.to_dict()["rod"]["model"] == "3d"


@pytest.mark.parametrize("key,value,fragment", [("model", "3D-ish", "rod.model"), ("poisson", 0.7, "rod.poisson"),
                                                ("poisson", "x", "rod.poisson"), ("diameter", -1.0, "rod.diameter")])
def test_bad_model_keys_rejected(key, value, fragment):
    with pytest.raises(ValueError, match=fragment):
        parse_scenario({**GOOD, "rod": {**GOOD["rod"], key: value}})


def test_shipped_3d_scenario_parses():
    from pathlib import Path

    sc = load_scenario(Path(__file__).parent.parent / "scenarios" / "n2-free-3d.toml")
    assert sc.rod.model == "3d" and sc.load.path == (0.0, 250.0, 0.0)


# ----------------------------------------------------------------------------- self-contact distance
def test_contact_distance():
    # the n-covered rest circle lies on itself: distance 0, flagged
    from drod.rod3d import model as M

    m = M.Rod3DModel(2, 80)
    assert contact.min_distance(M.nodes(m, M.rest_state(m))) < 1e-9
    # a straight rod has no non-neighbouring pair within reach
    x = np.zeros((41, 3))
    x[:, 0] = np.linspace(0, 1, 41)
    assert contact.min_distance(x, diameter=0.01) == math.inf
    # a helix of radius R and pitch p: its windings are p apart (to O(p^2/R)), i.e. p/d diameters
    R, p, turns, N = 0.05, 0.01, 2.0, 400
    s = np.linspace(0.0, 1.0, N + 1)
    c = 2 * math.pi * turns
    L = math.hypot(c * R, p * turns)  # arclength of the helix per unit of s
    t = s * c
    helix = np.column_stack([R * np.cos(t), R * np.sin(t), p * t / (2 * math.pi)]) / L
    d = 0.002 / L
    got = contact.min_distance(helix, diameter=d)
    assert got == pytest.approx((p / L) / d, rel=0.02)  # the pitch's chord vs its axial distance: ~1e-2


# ----------------------------------------------------------------------------- ramps
@pytest.fixture(scope="module")
def ramp():
    return run_ramp3d(2, 40, Ramp3DParams(path=(0.0, 60.0, 0.0), step=4.0))


@pytest.mark.slow
def test_ramp_finds_the_out_of_plane_bifurcation(ramp):
    assert ramp.success, ramp.message
    up = [e for e in ramp.events if e.direction == "up"]
    assert [e.kind for e in up] == ["out-of-plane bifurcation"]
    e = up[0]
    onset = out_of_plane_onset(2, 40, poisson=0.35)
    lo, hi = e.bracket
    # localised to fold_tol = 1e-6 relative, and containing the onset located on the planar states
    assert hi - lo <= 1e-6 * hi * 1.0001 and lo <= onset.alpha <= hi + 1e-9
    assert e.mirror == "+z" and e.after.tip_z > 0 and e.after.stable


@pytest.mark.slow
def test_ramp_is_planar_below_and_3d_above(ramp):
    onset = out_of_plane_onset(2, 40, poisson=0.35).alpha
    for r in ramp.records:
        if r.alpha < onset - 1e-6 and r.direction == "up":
            assert r.max_out_of_plane < 1e-12 and r.max_twist < 1e-9  # round-off: planar
        elif r.alpha < onset - 1e-6:
            # unloading, the 3D branch has merged back into the plane at the pitchfork; just below
            # it the out-of-plane mode's eigenvalue is ~1e-5, so the Newton tolerance 1e-10 rad
            # leaves up to ~1e-11 L of tilt there (measured), not round-off
            assert r.max_out_of_plane < 1e-8
        elif r.alpha > onset + 2.0:
            assert r.max_out_of_plane > 1e-2  # well off the plane (0.1 L at alpha = 60)
    # every accepted state is stable, and the last (unloaded back to 0) is the rest shape again
    assert all(r.stable for r in ramp.records)
    assert ramp.records[-1].alpha == 0.0 and ramp.records[-1].max_out_of_plane < 1e-9


@pytest.mark.slow
def test_ramp_is_deterministic(ramp):
    again = run_ramp3d(2, 40, Ramp3DParams(path=(0.0, 60.0, 0.0), step=4.0))
    assert [r.alpha for r in again.records] == [r.alpha for r in ramp.records]
    assert np.array_equal(again.records[-5].quats, ramp.records[-5].quats)


def test_ramp_params_validated():
    with pytest.raises(ValueError, match="step"):
        Ramp3DParams(path=(0.0, 1.0), step=0.0)
    with pytest.raises(ValueError, match="path"):
        Ramp3DParams(path=(1.0, 2.0), step=1.0)
    with pytest.raises(ValueError, match="poisson"):
        Ramp3DParams(path=(0.0, 1.0), step=1.0, poisson=0.9)


@pytest.mark.slow
def test_cli_3d_ramp_writes_its_files(tmp_path):
    scen = tmp_path / "s.toml"
    scen.write_text('# a small 3D ramp\nname = "s3"\n[rod]\nn = 2\nsegments = 40\nmodel = "3d"\n'
                    '[load]\npath = [0.0, 50.0]\nstep = 5.0\n')
    out = tmp_path / "out"
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 0
    for f in ("equilibria.csv", "jumps.json", "summary.json", "ramp.png", "ramp.rrd"):
        assert (out / f).is_file(), f
    jumps = json.loads((out / "jumps.json").read_text())
    assert len(jumps) == 1 and jumps[0]["kind"] == "out-of-plane bifurcation"
    assert {"bracket", "landing", "mirror", "direction", "alpha"} <= set(jumps[0])
    head = (out / "equilibria.csv").read_text().splitlines()[0].split(",")
    assert "tip_z" in head and "min_distance_d" in head and "passes_through" in head
    # a finished run has nothing to resume (as for a planar ramp)
    assert main(["ramp", str(scen), "--out", str(out), "--resume", "--quiet"]) == 0
    # the recording holds the 3D view and the out-of-plane scalars, one rod per equilibrium
    from rerun.chunk import RrdReader

    paths = {}
    for chunk in RrdReader(out / "ramp.rrd").stream():
        paths[chunk.entity_path] = paths.get(chunk.entity_path, 0) + 1
    for entity in ("/world/rod", "/world/rest_plane", "/scalars/tip_z", "/scalars/max_twist", "/events/jumps"):
        assert entity in paths, (entity, sorted(paths))


def test_interrupted_3d_ramp_resumes_to_the_same_result(tmp_path, monkeypatch):
    """A 3D ramp interrupted past its bifurcation (Ctrl-C between a CSV row and its checkpoint)
    and resumed writes the rows and events of the uninterrupted run, bit for bit but timings."""
    import csv

    import drod.rod3d.ramp as api
    from helpers import InterruptAfter

    scen = tmp_path / "s.toml"
    scen.write_text('name = "r3"\n[rod]\nn = 2\nsegments = 40\nmodel = "3d"\n[load]\npath = [0.0, 60.0, 0.0]\n'
                    'step = 4.0\n[output]\nrerun = false\nfigures = false\n')
    full, out = tmp_path / "full", tmp_path / "out"
    assert main(["ramp", str(scen), "--out", str(full), "--quiet"]) == 0
    full_rows = list(csv.DictReader((full / "equilibria.csv").open()))
    real = api.run_ramp3d
    stop = InterruptAfter(2 * len(full_rows) // 3)
    monkeypatch.setattr(api, "run_ramp3d", lambda *a, observers=(), **kw: real(*a, observers=list(observers) + [stop],
                                                                              **kw))
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 130
    assert len(list(csv.DictReader((out / "equilibria.csv").open()))) == stop.after  # each row written as obtained
    assert not (out / "summary.json").exists()
    assert len(json.loads((out / "jumps.json").read_text())) == 1  # interrupted past the bifurcation
    monkeypatch.setattr(api, "run_ramp3d", real)
    assert main(["ramp", str(scen), "--out", str(out), "--resume", "--quiet"]) == 0
    rows = list(csv.DictReader((out / "equilibria.csv").open()))
    untimed = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    assert untimed(rows) == untimed(full_rows)

    def untimed_events(path):
        events = json.loads(path.read_text())
        for e in events:
            for side in ("before", "landing"):
                e[side].pop("wall_s")
        return events

    events = untimed_events(out / "jumps.json")
    assert events == untimed_events(full / "jumps.json") and len(events) == 1
    a, b = (json.loads((d / "summary.json").read_text())["totals"] for d in (out, full))
    assert a == b  # a resumed run counts what the uninterrupted one does
