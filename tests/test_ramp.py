"""Load ramps: jumps at the reference folds, landing on the reference stable branch, resumable
output, rerun recordings that read back."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from drod.cli import main
from helpers import interrupt_ramps
from drod.der.model import RodModel, gradient, hessian
from drod.ramp import RampParams, compare_jumps, run_ramp
from drod.reference import compute_branch
from drod.der.relax import RelaxParams

# Resolution of the ramp tests. The DER's fold alpha converges at O(1/N^2) to the continuum fold
# (tests/test_relax.py checks the order); at N = 40 its relative error is a few 1e-4.
N = 40


def _fold_tol(n: float, n_segments: int) -> float:
    """Tolerance on the relative error of a DER fold alpha at N segments: n^2 / N^2.

    The DER's fold alpha converges at second order; its measured error constant
    |alpha_N / alpha_ref - 1| * N^2 is 1.5 and 2.8 for n = 2's folds and 3.8 to 6.4 for n = 3's
    (N = 40 and 80; ~0.7 n^2 in all). n^2 leaves a margin of 1.4 over the worst of them, far
    more than the bisection's own width (fold_tol = 1e-6)."""
    return n**2 / n_segments**2


def _landing_shape_tol(n: float, n_segments: int) -> float:
    """Tolerance on the landing state's shape error against the reference state of the same shape
    (max edge-angle difference, rad): 24 n^2 / N^2. The DER's angle error is C_n h^2 with C_n =
    20 (n = 2) and 48 (n = 3) (results/failure/README.md, der_error); 24 n^2 leaves a margin of >= 2
    and is still far below the > 1 rad between coexisting states at the same load, so a landing
    matched to the wrong state fails (a clamp-curvature tolerance could not tell them apart:
    states at the same tip height share the clamp curvature)."""
    return 24.0 * n**2 / n_segments**2


def der_fold(n: float, segments: int, phi: np.ndarray, alpha: float) -> tuple[float, np.ndarray]:
    """The DER's own fold next to (phi, alpha), located independently of the ramp: Newton (numpy,
    dense) on the Moore-Spence system of the discrete equations, g(phi, alpha) = 0, H(phi, alpha)
    v = 0, v0 . v = 1, started from a state near the fold and the lowest Hessian eigenvector."""
    m = RodModel(n, segments)
    N = m.segments
    hW = m.h * m.weights
    d, o = hessian(m, phi, alpha)
    H = np.diag(d) + np.diag(o, 1) + np.diag(o, -1)
    w, V = np.linalg.eigh(H)
    v0 = V[:, 0] / np.linalg.norm(V[:, 0])
    z = np.concatenate([phi, v0, [alpha]])
    for _ in range(60):
        ph, v, a = z[:N], z[N:2 * N], z[-1]
        d, o = hessian(m, ph, a)
        H = np.diag(d) + np.diag(o, 1) + np.diag(o, -1)
        F = np.concatenate([gradient(m, ph, a), H @ v, [v0 @ v - 1.0]])
        J = np.zeros((2 * N + 1, 2 * N + 1))
        J[:N, :N] = H
        J[:N, -1] = hW * np.cos(ph)  # dg/dalpha
        J[N:2 * N, :N] = np.diag(-a * hW * np.cos(ph) * v)  # d(Hv)/dphi: the load's diagonal only
        J[N:2 * N, N:2 * N] = H
        J[N:2 * N, -1] = -hW * np.sin(ph) * v  # d(Hv)/dalpha
        J[-1, N:2 * N] = v0
        dz = np.linalg.solve(J, -F)
        z = z + dz
        if np.abs(dz).max() < 1e-13 * max(1.0, abs(z[-1])):
            break
    return float(z[-1]), z[:N]


@pytest.fixture(scope="module")
def branch2():
    return compute_branch(2, alpha_max=310.0)


@pytest.fixture(scope="module")
def ramp2():
    params = RampParams(path=(0.0, 300.0, 0.0), step=5.0)
    return run_ramp(2, N, params)


def test_n2_one_jump_each_way_at_the_reference_folds(ramp2, branch2):
    assert ramp2.success, ramp2.message
    ups = [j for j in ramp2.jumps if j.direction == "up"]
    downs = [j for j in ramp2.jumps if j.direction == "down"]
    assert len(ups) == 1 and len(downs) == 1
    for jump in ramp2.jumps:
        lo, hi = jump.bracket
        assert hi - lo <= 1e-6 * max(jump.alpha, 1.0) * 1.0000001  # localised to fold_tol
        # the DER's own fold, located by an independent Newton on the discrete fold conditions,
        # lies inside the bracket (to its rounding: 1e-12 relative)
        alpha_f, _ = der_fold(2, N, jump.before.phi, jump.before.alpha)
        assert lo - 1e-12 * alpha_f <= alpha_f <= hi + 1e-12 * alpha_f, (lo, alpha_f, hi)
    jumps = compare_jumps(ramp2.jumps, branch2.folds, n=2, branch=branch2)
    for j in jumps:
        assert j["relative_error"] < _fold_tol(2, N), j
        # the landing state is a stable DER equilibrium: the reference state of its shape, on the
        # piece an ideal ramp reaches (up: piece 1, reached by one snap; down: back on piece 0)
        assert j["after"]["stable"]
        assert j["landing_shape_error"] < _landing_shape_tol(2, N), j
    assert [j["landing_piece"] for j in jumps] == [1, 0]


@pytest.mark.slow
def test_coarse_localisation_gives_no_spurious_jump():
    """Just below a fold the branch bends like sqrt(alpha_f - alpha): with fold_tol = 1e-4 a step
    of the localisation width deviates from the tangent prediction by more than continuity_tol
    without any snap. The reversibility check must keep it from being reported as a jump (it was,
    before: two up-jumps at N = 100, 0.01 apart)."""
    res = run_ramp(2, 100, RampParams(path=(0.0, 300.0, 0.0), step=2.0, fold_tol=1e-4))
    assert [j.direction for j in res.jumps] == ["up", "down"]


@pytest.mark.parametrize("method", ["viscous", "kinetic"])
def test_explicit_and_preconditioned_ramps_find_the_same_jumps(method, ramp2):
    """The default (preconditioned, ``ramp2``) and the explicit schemes land on the same equilibria:
    the same jumps to within the localisation width (fold_tol = 1e-6 relative, both brackets)."""
    res = run_ramp(2, N, RampParams(path=(0.0, 300.0, 0.0), step=5.0), relax_params=RelaxParams(method=method))
    assert [j.direction for j in res.jumps] == [j.direction for j in ramp2.jumps]
    for a, b in zip(res.jumps, ramp2.jumps):
        assert abs(a.alpha - b.alpha) <= 2e-6 * b.alpha


def test_ramp_equilibria_are_stable_and_converged(ramp2):
    assert all(r.status == "converged" for r in ramp2.records)
    assert all(r.stable for r in ramp2.records)
    alphas = [r.alpha for r in ramp2.records]
    assert alphas[0] == 0.0 and alphas[-1] == 0.0 and max(alphas) == 300.0


def test_n1_has_no_jumps():
    res = run_ramp(1, 30, RampParams(path=(0.0, 400.0, 0.0), step=10.0))
    assert res.success and res.jumps == []


@pytest.mark.slow
@pytest.mark.parametrize("n", [3])
def test_n3_two_jumps_each_way(n):
    br = compute_branch(n, alpha_max=720.0)
    res = run_ramp(n, N, RampParams(path=(0.0, 700.0, 0.0), step=10.0))
    assert res.success, res.message
    assert sum(j.direction == "up" for j in res.jumps) == 2
    assert sum(j.direction == "down" for j in res.jumps) == 2
    jumps = compare_jumps(res.jumps, br.folds, n=n, branch=br)
    for j in jumps:
        assert j["relative_error"] < _fold_tol(n, N), j
        assert j["after"]["stable"]
        assert j["landing_shape_error"] < _landing_shape_tol(n, N), j
    # two snaps up (pieces 0 -> 1 -> 2), two down (2 -> 1 -> 0)
    assert [j["landing_piece"] for j in jumps] == [1, 2, 1, 0]


# ---------------------------------------------------------------------------------------------
# the command: outputs, rerun read-back, interruption and resume, bad input

SCEN = """\
# test scenario
name = "t-n2"
[rod]
n = 2
segments = 30
[load]
path = [0.0, 200.0, 0.0]
step = 5.0
[output]
rerun = {rerun}
figures = {figures}
"""


def _scenario(tmp_path, *, rerun=True, figures=True) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(SCEN.format(rerun=str(rerun).lower(), figures=str(figures).lower()))
    return p


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("full")
    out = tmp / "out"
    assert main(["ramp", str(_scenario(tmp)), "--out", str(out), "--quiet"]) == 0
    return out


def test_outputs_written(full_run):
    with (full_run / "equilibria.csv").open() as f:
        rows = list(csv.DictReader(f))
    for col in ("alpha", "direction", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy", "residual", "iterations", "status"):
        assert col in rows[0]
    assert {r["direction"] for r in rows} == {"up", "down"}
    jumps = json.loads((full_run / "jumps.json").read_text())
    assert [j["direction"] for j in jumps] == ["up", "down"]
    for j in jumps:
        for key in ("direction", "alpha", "bracket", "reference_alpha", "relative_error"):
            assert key in j
    summary = json.loads((full_run / "summary.json").read_text())
    assert summary["totals"]["jumps"] == 2 and summary["wall_s"] > 0
    assert "warp" in summary["versions"] and summary["scenario"]["name"] == "t-n2"
    assert (full_run / "ramp.png").stat().st_size > 10_000


def test_rrd_reads_back(full_run):
    from rerun.chunk import RrdReader

    rows = list(csv.DictReader((full_run / "equilibria.csv").open()))
    shapes, scalars, texts, static = 0, set(), [], set()
    for chunk in RrdReader(full_run / "ramp.rrd").stream():
        rb = chunk.to_record_batch()
        path = chunk.entity_path
        if chunk.is_static:
            static.add(path)
        if path == "/rod/shape":
            # the step timeline only (alpha is a scalar): scrubbing never flips branches
            assert "step" in chunk.timeline_names and "alpha" not in chunk.timeline_names
            col = rb.column("LineStrips2D:strips").to_pylist()
            shapes += len(col)
            pts = np.asarray(col[0][0])
            assert pts.shape == (31, 2) and np.allclose(pts[0], 0.0)
        if path.startswith("/scalars/"):
            scalars.add(path.split("/")[-1])
        if path == "/events/jumps":
            texts += [t for row in rb.column("TextLog:text").to_pylist() for t in row]
    assert shapes == len(rows)
    assert {"alpha", "clamp_curvature", "tip_x", "tip_y", "energy", "residual", "iterations"} <= scalars
    assert len(texts) == 2
    assert all(t.startswith("jump ") for t in texts)
    assert "up" in texts[0] and "down" in texts[1]
    assert "/reference/folds" in static and any(p.startswith("/reference/branch") for p in static)


def test_interrupted_run_resumes_to_the_same_result(tmp_path, full_run, monkeypatch):
    import drod.ramp as cmd  # drod ramp looks run_ramp up here at call time

    scen = _scenario(tmp_path, rerun=False, figures=False)
    out = tmp_path / "out"
    full_rows = list(csv.DictReader((full_run / "equilibria.csv").open()))
    # interrupt after 2/3 of the equilibria (past the up-jump), through an extra observer
    real, stop = interrupt_ramps(monkeypatch, 2 * len(full_rows) // 3)
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 130
    kept = list(csv.DictReader((out / "equilibria.csv").open()))
    assert len(kept) == stop.after  # every accepted equilibrium was written
    assert not (out / "summary.json").exists()
    monkeypatch.setattr(cmd, "run_ramp", real)
    assert main(["ramp", str(scen), "--out", str(out), "--resume", "--quiet"]) == 0
    rows = list(csv.DictReader((out / "equilibria.csv").open()))
    untimed = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    # deterministic: the resumed run equals the uninterrupted one, bit for bit (but for timings)
    assert untimed(rows) == untimed(full_rows)
    def untimed_jumps(path):
        jumps = json.loads(path.read_text())
        for j in jumps:
            for side in ("before", "after"):
                j[side].pop("wall_s", None)
        return jumps

    assert untimed_jumps(out / "jumps.json") == untimed_jumps(full_run / "jumps.json")


def test_resume_without_a_run_is_a_clear_error(tmp_path, capsys):
    assert main(["ramp", str(_scenario(tmp_path)), "--out", str(tmp_path / "none"), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drod: error: cannot resume") and "\n" not in err


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("name = 'x'\n[rod]\nn = 0\nsegments = 10\n[load]\npath=[0.0, 1.0]\nstep=1.0\n", "rod.n' must be > 0"),
        ("name = 'x'\n[rod]\nn = 2\nsegments = -3\n[load]\npath=[0.0, 1.0]\nstep=1.0\n", "rod.segments"),
        ("name = 'x'\n[rod]\nn = 2\nsegments = 10\n[load]\npath=[0.0, 1.0]\nstep=1.0\nspeed=3\n", "unknown key 'speed'"),
        ("name = 'x'\n[rod]\nn = 2\nsegments = 10\n[load]\npath=[0.0, 1.0]\nstep=1.0\n[relax]\nmethod='magic'\n", "magic"),
        ("this is not toml", "not valid TOML"),
    ],
)
def test_malformed_scenarios_rejected_by_the_command(tmp_path, capsys, text, fragment):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    assert main(["ramp", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drod: error:") and fragment in err and "\n" not in err
