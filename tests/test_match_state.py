"""drod.reference.match_state evaluates its candidates' theta at the edge midpoints in one
recurrence (bvp._thetas_at); the distances, and so the state it picks, are bit for bit those of
each candidate's own Solution.theta (numpy's chebval), the rule it always applied."""

import numpy as np
import pytest

from drod.reference import Solution, compute_branch, match_state


@pytest.fixture(scope="module")
def branch():
    # n = 2 past its fold pair (180.5 / 158.5): a window where two stable pieces coexist
    return compute_branch(2.0, alpha_max=200.0)


def _by_theta(branch, alpha, phi):
    """match_state's rule spelled out on each candidate's Solution.theta: (piece, distance) pairs."""
    s = (np.arange(phi.size) + 0.5) / phi.size
    out = []
    for p in branch.stable_pieces:
        if p.alpha_min <= alpha <= p.alpha_max and p.alphas.size >= 2:
            sol = Solution(branch.n, alpha, p.guess(alpha), branch.grid)
            out.append((p, float(np.max(np.abs(phi - sol.theta(s))))))
    return out


def test_match_state_distances_bit_for_bit(branch):
    rng = np.random.default_rng(7)
    pairs = 0
    for alpha in np.concatenate([np.linspace(0.0, 200.0, 41), [158.6, 165.0, 170.0, 175.0, 180.4]]):
        for N in (24, 50):
            for phi in (rng.normal(0.0, 3.0, N), -np.linspace(0.0, 4 * np.pi, N) + rng.normal(0.0, 0.2, N)):
                want = _by_theta(branch, float(alpha), phi)
                got = match_state(branch, float(alpha), edge_angles=phi, tol=None, refine=False)
                if not want:
                    assert got is None
                    continue
                piece, dist = min(want, key=lambda w: w[1])
                assert got[0] is piece and got[2] == dist  # exact: the same operations
                pairs += len(want) > 1
    assert pairs > 0  # the bistable window was exercised (two candidates in one recurrence)
