"""The figures' smooth branch curve against Newton-refined reference solutions, and the figure
functions on a real branch."""

import numpy as np
import pytest

from drod import plots
from drod.reference import compute_branch


@pytest.fixture(scope="module")
def branch2():
    return compute_branch(2, alpha_max=300.0)


def test_smooth_branch_passes_through_the_points_and_beats_the_polyline(branch2):
    """The Hermite curve holds every branch point exactly, and between points it lies closer to
    the equilibrium Newton finds at the same alpha (the refinement that the figures avoid) than
    the polyline through the points does: it removes the kinks, not just hides them."""
    runs = plots.smooth_branch(branch2, "tip_angle")
    a = np.concatenate([r[1] for r in runs])
    q = np.concatenate([r[2] for r in runs])
    for ak, qk in zip(branch2.alpha, branch2.tip_angle):
        assert np.min(np.hypot(a - ak, q - qk)) < 1e-9 * max(1.0, ak)  # a node of the interpolant
    # midpoints of the stable segments of the first piece, below the first fold (single-valued
    # in alpha there, so the Newton solution at that alpha is the same state)
    piece = branch2.stable_pieces[0]
    k_fold = branch2.folds[0].index
    errs_smooth, errs_poly = [], []
    for k in range(0, k_fold - 1, 3):
        a0, a1 = branch2.alpha[k], branch2.alpha[k + 1]
        am = 0.5 * (a0 + a1)
        sol = piece.solution_at(branch2, float(am))
        assert sol is not None
        # the curve's samples between node k and node k + 1, in curve order
        i0, i1 = (int(np.argmin(np.hypot(a - branch2.alpha[j], q - branch2.tip_angle[j]))) for j in (k, k + 1))
        errs_smooth.append(abs(np.interp(am, a[i0:i1 + 1], q[i0:i1 + 1]) - sol.tip_angle))
        errs_poly.append(abs(np.interp(am, [a0, a1], [branch2.tip_angle[k], branch2.tip_angle[k + 1]]) - sol.tip_angle))
    # Hermite is O(h^4) against the polyline's O(h^2): at least 10x closer, and below 1e-3 rad
    # (a thousandth of a coil, far below a line's width in any figure)
    assert max(errs_smooth) < 1e-3
    assert np.median(errs_smooth) * 10 < np.median(errs_poly)


def test_figures_draw_from_a_branch(tmp_path, branch2):
    plots.bifurcation_figure(branch2, tmp_path / "b.png")
    shapes = plots.pick_shapes(branch2)
    assert shapes[0].alpha == 0.0 and all(s.stable for s in shapes)
    assert len(shapes) == 1 + len(branch2.stable_pieces)  # the rest shape and one per stable piece
    plots.shapes_figure(shapes, tmp_path / "s.png")
    plots.hamiltonian_figure(plots.pick_solutions(branch2, 4), tmp_path / "h.png")
    for name in ("b.png", "s.png", "h.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    with pytest.raises(ValueError):
        plots.smooth_branch(branch2, "energy")
    with pytest.raises(ValueError):
        plots.shapes_figure([])
