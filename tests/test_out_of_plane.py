"""The out-of-plane stability operator (drod.reference.out_of_plane) against a closed form and an
independent 3D discrete elastic rod (tests/rod3d_reference.py).

1. alpha = 0, tip force normal to the plane: the clamped circular arc of radius R = 1 / (2 pi n) and
   angle Phi = 2 pi n, by Castigliano (docs/out-of-plane.md, (OP7)).
2. The 3D DER's Hessian at drod.der's planar equilibrium, restricted to (beta, tau), in the metric
   sum h (beta^2 + tau^2): its lowest eigenvalue converges at order 2 in 1/N to the reference's.
3. Damped (overdamped, gradient-flow) dynamics of the nonlinear 3D rod from the planar state plus a
   small out-of-plane perturbation grows where the reference eigenvalue is negative and decays
   where it is positive, at the rate the eigenvalue gives.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import lu_factor, lu_solve

from drod.reference import compute_branch, equilibrium
from drod.reference.out_of_plane import (OnsetParams, out_of_plane_eigenvalue, out_of_plane_mode,
                                         out_of_plane_onsets, out_of_plane_operator)
from rod3d_reference import Rod3D


def arc_tip_compliance(n: float, nu: float) -> float:
    """delta / P of the clamped arc (K = 1, C = 1 / (1 + nu), L = 1): (OP7) of docs/out-of-plane.md,
    delta = P R^3 [ (Phi/2 - sin 2Phi / 4) / K + (3 Phi / 2 - 2 sin Phi + sin 2Phi / 4) / C ]."""
    R, P = 1.0 / (2.0 * math.pi * n), 2.0 * math.pi * n
    return R**3 * ((P / 2 - math.sin(2 * P) / 4) + (1.0 + nu) * (1.5 * P - 2 * math.sin(P) + math.sin(2 * P) / 4))


@pytest.mark.parametrize("n", [0.5, 1.0, 2.0, 3.7])
@pytest.mark.parametrize("nu", [0.0, 0.35, 0.5])
def test_tip_force_matches_castigliano_at_rest(n, nu):
    sol = equilibrium(n, 0.0)
    op = out_of_plane_operator(sol, poisson=nu)
    x = op.tip_response(1.0)
    tip = -float(op.load_p1 @ x)  # z(1) = -int p1 ds
    # 1e-8: the bar; measured 2e-11..2e-10 (round-off of the spectral D on M = 64..104)
    assert tip == pytest.approx(arc_tip_compliance(n, nu), rel=1e-8)


def test_rest_arc_is_out_of_plane_stable_and_nu0_matches_in_plane():
    # At alpha = 0 with C = K (nu = 0) the bend-twist operator of the ring has the in-plane
    # operator's lowest eigenvalue pi^2 / 4 (the clamped-free -d^2/ds^2): the rotation field
    # psi of the unloaded rod sees only |psi'|^2 when K = C (bending and twist strain are psi' in
    # the material frame; the eigenvalue is double, psi = f(s) e for any fixed in-plane e).
    # 1e-8: measured 3e-10 and 5e-10 (n = 1, 2.5), the round-off of the W^-1/2-scaled pencil (its
    # entries reach ~M^6 at the end nodes) on a double eigenvalue.
    for n in (1.0, 2.5):
        sol = equilibrium(n, 0.0)
        assert out_of_plane_eigenvalue(sol, poisson=0.0) == pytest.approx(math.pi**2 / 4, abs=1e-8)
        assert 0 < out_of_plane_eigenvalue(sol, poisson=0.5) < math.pi**2 / 4  # softer twist, lower


def test_bad_poisson_is_refused():
    sol = equilibrium(2.0, 0.0)
    for bad in (-0.1, 0.6, float("nan"), "0.3", True):
        with pytest.raises(ValueError, match="poisson"):
            out_of_plane_eigenvalue(sol, poisson=bad)


def test_mode_is_normalised_and_an_eigenvector():
    sol = equilibrium(2.0, 100.0)
    mode = out_of_plane_mode(sol, poisson=0.35)
    w = sol.grid.w
    # normalisation int (p1^2 + p3^2) = 1 by the grid's own quadrature (round-off)
    assert float(w @ (mode.tilt**2 + mode.twist**2)) == pytest.approx(1.0, rel=1e-12)
    assert mode.eigenvalue == pytest.approx(out_of_plane_eigenvalue(sol, poisson=0.35), rel=1e-10)
    op = out_of_plane_operator(sol, poisson=0.35)
    m = sol.grid.m
    x = np.concatenate([mode.tilt[1:], mode.twist[1:]])
    r = op.stiffness @ x - mode.eigenvalue * op.mass * x
    # residual relative to |A| |x|: 1e-8, the inverse iteration's stopping test (ChebyshevGrid's)
    assert np.linalg.norm(r) / (np.linalg.norm(op.stiffness, 2) * np.linalg.norm(x)) < 1e-8
    assert mode.displacement[0] == 0.0 and np.max(mode.displacement) > 0
    assert m + 1 == mode.s.size


# --- the 3D DER -----------------------------------------------------------------------------------

def planar_der_phi(n, alpha, N, sol):
    """drod.der's planar equilibrium on the reference's piece: relaxed from the reference state at
    the edge midpoints (so that near a fold the DER lands on the same piece)."""
    from drod.der import relax

    s = (np.arange(N) + 0.5) / N
    res = relax(n, alpha, N, phi0=sol.theta(s))
    assert res.converged and res.stable, res.message
    return res.phi


# n, alpha: a load where the planar state is stable out of plane, one past the onset, one near the
# first fold (n = 2: fold at 180.53, in-plane eigenvalue 0.44 at 179; n = 3: fold 299.33)
CASES = [(2.0, 30.0), (2.0, 100.0), (2.0, 179.0), (3.0, 40.0), (3.0, 150.0), (3.0, 297.0)]


@pytest.mark.slow
@pytest.mark.parametrize("n,alpha", CASES)
def test_der3d_eigenvalue_converges_at_order_2(n, alpha):
    nu = 0.35
    sol = equilibrium(n, alpha)
    ref = out_of_plane_eigenvalue(sol, poisson=nu)
    Ns = np.array([40, 80, 160])
    errs, lams = [], []
    for N in Ns:
        phi = planar_der_phi(n, alpha, N, sol)
        rod = Rod3D(n, phi, poisson=nu, alpha=alpha)
        q = rod.base()
        H = rod.hessian(q)
        # the planar DER state is an equilibrium of the 3D rod (it reduces to the planar DER in the
        # plane): gradient at the relaxation's tolerance (1e-10 rad x Hessian scale 1/h)
        assert np.max(np.abs(rod.gradient(q))) < 1e-7
        # in-plane and out-of-plane decouple (z -> -z symmetry): the cross block vanishes
        assert np.max(np.abs(H[:N, N:])) < 1e-9 * np.max(np.abs(H))
        lam = np.linalg.eigvalsh(rod.out_of_plane_block(H) / rod.h)[0]
        lams.append(lam)
        errs.append(abs(lam - ref))
    order = -np.polyfit(np.log(Ns), np.log(errs), 1)[0]
    # the window for a second-order discretisation (measured 1.94-1.99 over CASES)
    assert 1.8 <= order <= 2.2, (errs, order)
    # and it converges to the reference, not near it: the Richardson extrapolation of N = 80, 160
    # removes the h^2 term, leaving O(h^3) or smaller; measured <= 0.02 of the N = 160 error
    richardson = (4.0 * lams[-1] - lams[-2]) / 3.0
    assert abs(richardson - ref) < 0.1 * errs[-1], (richardson, ref, errs)


@pytest.mark.slow
@pytest.mark.parametrize("alpha,expect", [(30.0, "decay"), (100.0, "grow")])
def test_der3d_perturbed_relaxation_follows_the_sign(alpha, expect):
    """Gradient flow dq/dt = -grad E / h (overdamped dynamics in the metric of (OP2)) of the
    nonlinear 3D rod, linearly implicit with the Hessian at the planar state frozen (step factor
    1 / (1 + dt lambda) per mode), from the planar DER state plus 1e-6 rad out of plane."""
    n, nu, N = 2.0, 0.35, 40
    sol = equilibrium(n, alpha)
    ref = out_of_plane_eigenvalue(sol, poisson=nu)
    assert (ref < 0) == (expect == "grow")
    phi = planar_der_phi(n, alpha, N, sol)
    rod = Rod3D(n, phi, poisson=nu, alpha=alpha)
    q0 = rod.base()
    H0 = rod.hessian(q0)
    dt = 0.02  # 1 + dt lambda > 0 for every mode (lambda > -50 measured for n = 2)
    lu = lu_factor(rod.h * np.eye(3 * N) + dt * H0)
    rng = np.random.default_rng(7)  # deterministic perturbation
    q = q0.copy()
    q[N:] += 1e-6 * rng.standard_normal(2 * N)
    amp0 = np.linalg.norm(q[N:])
    amps = []
    # at most 200 steps; a growing mode is stopped at 1e4 x its start (amplitude 1e-2 rad: still
    # the linear regime, where the rate is the eigenvalue's)
    for _ in range(200):
        q = q - dt * lu_solve(lu, rod.gradient(q))
        amps.append(np.linalg.norm(q[N:]))
        if amps[-1] > 1e4 * amp0:
            break
    amps = np.array(amps)
    # the out-of-plane amplitude's late growth factor per step is 1 / (1 + dt lambda) of the
    # slowest-decaying / fastest-growing mode: its lambda from the last 20 steps
    rate = (amps[-1] / amps[-21]) ** (1.0 / 20)
    lam = (1.0 / rate - 1.0) / dt
    if expect == "grow":
        assert amps[-1] > 1e4 * amp0
    else:
        assert amps[-1] < 0.5 * amp0
    # the rate gives the lowest eigenvalue of the discrete rod: at N = 40 that is the reference's
    # to its O(h^2) error, measured 0.14 (alpha = 30) and 1.02 (alpha = 100); 1.5 bounds both
    assert abs(lam - ref) < 1.5, (lam, ref)
    # and the in-plane part stays at its equilibrium to second order in the perturbation
    assert np.max(np.abs(q[:N] - q0[:N])) < 1e-6 * max(1.0, (amps[-1] / 1e-6) ** 2)


def test_onsets_along_the_n2_branch():
    """One loss on piece 0 of n = 2 (nu = 0.35), located to the asked 1e-8 in alpha, inside its
    bracket, with eigenvalue ~0 there and of opposite signs either side."""
    branch = compute_branch(2.0, alpha_max=200.0)
    res = out_of_plane_onsets(branch, poisson=0.35)
    assert res.success, res.message
    first = res.onsets[0]
    assert first.kind == "loss" and first.piece == 0 and first.located
    lo, hi = first.bracket
    assert lo <= first.alpha <= hi and hi - lo <= 1e-8
    assert abs(first.mode.eigenvalue) < 1e-6  # at the located root (eigenvalue slope ~0.1 per unit alpha)
    piece = branch.stable_pieces[0]
    below = out_of_plane_eigenvalue(piece.solution_at(branch, lo - 1e-3), poisson=0.35)
    above = out_of_plane_eigenvalue(piece.solution_at(branch, hi + 1e-3), poisson=0.35)
    assert below > 0 > above
    assert res.eigenvalue.shape == (len(branch),)
    with pytest.raises(ValueError, match="alpha_tol"):
        OnsetParams(alpha_tol=0)


def test_continue_out_of_plane_writes_column_and_onsets(tmp_path):
    import csv
    import json

    from drod.cli.main import main

    out = tmp_path / "c"
    rc = main(["continue", "--n", "2", "--alpha-max", "60", "--out-of-plane", "--poisson", "0.35", "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(open(out / "branch.csv")))
    lam = np.array([float(r["out_of_plane_eigenvalue"]) for r in rows])
    assert lam[0] > 0 > lam[-1]  # n = 2 loses out-of-plane stability at alpha = 44.31 (nu = 0.35)
    entries = json.loads((out / "folds.json").read_text())
    onsets = [e for e in entries if e["kind"].startswith("out_of_plane")]
    assert len(onsets) == 1 and onsets[0]["kind"] == "out_of_plane_loss" and onsets[0]["poisson"] == 0.35
    lo, hi = onsets[0]["bracket"]
    assert lo <= onsets[0]["alpha"] <= hi and hi - lo <= 1e-8
    k = onsets[0]["index"]
    assert lam[k] > 0 > lam[k + 1]
    assert (out / "bifurcation.png").stat().st_size > 0


def test_continue_poisson_flags_are_checked(tmp_path, capsys):
    from drod.cli.main import main

    assert main(["continue", "--n", "2", "--poisson", "0.3", "--out", str(tmp_path / "a")]) == 2
    assert main(["continue", "--n", "2", "--out-of-plane", "--poisson", "0.7", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "drod: error: --poisson is only used with --out-of-plane" in err and "[0, 0.5]" in err


def test_ramp_reports_the_first_out_of_plane_unstable_load(tmp_path):
    import json

    from drod.cli.main import main

    sc = tmp_path / "s.toml"
    sc.write_text('name = "oop"\n[rod]\nn = 2\nsegments = 40\n[load]\npath = [0.0, 60.0, 20.0]\nstep = 5.0\n'
                  '[output]\nrerun = false\nfigures = false\n')
    out = tmp_path / "o"
    assert main(["ramp", str(sc), "--out", str(out), "--quiet"]) == 0
    oop = json.loads((out / "summary.json").read_text())["out_of_plane"]
    up, down = oop["legs"]
    assert oop["poisson"] == 0.35 and up["direction"] == "up" and down["direction"] == "down"
    # the onset of n = 2 at nu = 0.35 is 44.31 (reference); the ramp's loads are multiples of 5
    assert up["onset_alpha"] == pytest.approx(44.30991013, abs=1e-6)  # located to 1e-10 relative
    assert up["first_unstable_alpha"] == pytest.approx(45.0)
    import csv

    rows = list(csv.DictReader(open(out / "equilibria.csv")))
    ups = [float(r["alpha"]) for r in rows if r["direction"] == "up"]
    assert up["piece"] == 0 and up["records"] == len(ups)
    assert up["unstable_records"] == sum(a > up["onset_alpha"] for a in ups)
    assert down["first_unstable_alpha"] is not None and down["first_unstable_alpha"] >= 44.31
    assert json.loads((out / "jumps.json").read_text()) == []  # no fold below 60


def test_eigenvalue_gradient_matches_finite_differences():
    from drod.reference import Solution
    from drod.reference.out_of_plane import eigenvalue_gradient

    sol = equilibrium(2.0, 100.0)
    mode = out_of_plane_mode(sol, poisson=0.35)
    m = sol.grid.m
    x = np.concatenate([mode.tilt[1:], mode.twist[1:]])
    gt, ga, gn = eigenvalue_gradient(sol, x, poisson=0.35)

    def lam(th=sol.theta_nodes, a=100.0, n=2.0):
        return out_of_plane_eigenvalue(Solution(n, a, th, sol.grid), poisson=0.35)

    d = np.random.default_rng(1).standard_normal(m + 1) * 1e-6
    # central differences: truncation ~h^2 lambda''' and round-off ~1e-10 / h; 1e-5 relative holds both
    assert (lam(th=sol.theta_nodes + d) - lam(th=sol.theta_nodes - d)) / 2 == pytest.approx(gt @ d, rel=1e-5)
    assert (lam(a=100.0 + 1e-5) - lam(a=100.0 - 1e-5)) / 2e-5 == pytest.approx(ga, rel=1e-5)
    assert (lam(n=2.0 + 1e-6) - lam(n=2.0 - 1e-6)) / 2e-6 == pytest.approx(gn, rel=1e-5)


@pytest.mark.slow
def test_traced_onset_curve_meets_the_branch_onsets():
    """A short piece of the n-continuation of the onset (n = 2 -> 2.3): its alpha at n = 2.25
    (interpolated between curve points) is the onset out_of_plane_onsets locates on that n's branch."""
    from drod.reference.bvp import ChebyshevGrid
    from drod.reference.out_of_plane import trace_onset_curve

    grid = ChebyshevGrid.get(128)
    o = out_of_plane_onsets(compute_branch(2.0, alpha_max=60.0), poisson=0.35).onsets[0]
    c = trace_onset_curve(grid, o.solution.theta(grid.s), o.alpha, 2.0, poisson=0.35, alpha_ref=10.0,
                          n_lo=1.95, n_hi=2.3, alpha_cap=200.0)
    assert c.status == "ok", c.status
    assert c.n.min() <= 1.95 + 1e-9 or c.n.max() >= 2.3 - 1e-9
    on = out_of_plane_onsets(compute_branch(2.25, alpha_max=70.0), poisson=0.35).onsets[0]
    k = int(np.searchsorted(c.n, 2.25))
    a = np.interp(2.25, c.n[k - 1:k + 1], c.alpha[k - 1:k + 1])
    # linear interpolation between points ~0.04 apart in n on a curve of curvature ~|d2alpha/dn2|
    # ~ 50: error <~ 0.01; the two grids (128 vs auto) agree to ~1e-9
    assert a == pytest.approx(on.alpha, abs=0.05)
    assert np.all(c.in_plane_stable)


@pytest.mark.slow
def test_folds_out_of_plane_writes_the_onset_curve(tmp_path):
    import json

    from drod.cli.main import main

    out = tmp_path / "f"
    assert main(["folds", "--n-min", "1.8", "--n-max", "2.6", "--out", str(out), "--out-of-plane", "--quiet",
                 "--workers", "1", "--no-confirm"]) == 0
    d = json.loads((out / "out_of_plane.json").read_text())
    assert d["status"] == "ok" and d["poisson"] == 0.35
    pts = np.array([p[:2] for p in d["curves"][0]["points"]])
    # the curve passes through n = 2's onset (44.31) and spans the window
    assert pts[:, 0].min() <= 1.8 + 1e-6 and pts[:, 0].max() >= 2.6 - 1e-6
    k = int(np.argmin(abs(pts[:, 0] - 2.0)))
    assert pts[k, 0] == pytest.approx(2.0, abs=1e-12) and pts[k, 1] == pytest.approx(44.3099101, abs=1e-5)
    assert (out / "foldmap.png").stat().st_size > 0
