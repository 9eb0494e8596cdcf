"""Robustness (issue 12): wrong answers reported as success, hangs, tracebacks, shared and stale
output. Each test here failed on the code before the fix it names."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from drod.cli import main
from helpers import interrupt_ramps
from drod.ramp import RampParams, compare_jumps, expected_jumps, run_ramp
from drod.ramp.check import (
    predict_jumps,
    reference_branch_for,
    reference_check,
    richardson_params,
    richardson_ramp,
)

# ---------------------------------------------------------------------------------------------
# item 1: down-jump landings matched by shape, and converging at the DER's order


@pytest.fixture(scope="module")
def n4_ramps():
    """n = 4 up past its three upper folds and back (path [0, 1700, 0]) at N = 60 and 120."""
    path = (0.0, 1700.0, 0.0)
    branch = reference_branch_for(path, 4)
    runs = {}
    for n_seg in (60, 120):
        res = run_ramp(4, n_seg, RampParams(path=path, step=10.0))
        assert res.success, res.message
        runs[n_seg] = compare_jumps(res.jumps, branch.folds, n=4, branch=branch)
    return path, branch, runs


def test_down_jump_landings_converge_at_second_order(n4_ramps):
    """Matched by clamp curvature (the old rule), 4 of these 6 landings were compared with the
    branch the rod had just left (states at one tip height share kappa0: kappa0^2 = 4 pi^2 n^2 -
    2 alpha y_tip), and the down-jumps' landing_tip_error was 1.6-2.6e-2 at both N. Matched by
    shape, the landing error is the DER's own discretisation error, O(h^2): halving h divides it
    by 4. The band [3, 5.5] allows the next order's share at N = 60 (measured 4.04-4.05)."""
    path, branch, runs = n4_ramps
    coarse, fine = runs[60], runs[120]
    assert [j["direction"] for j in coarse] == ["up"] * 3 + ["down"] * 3
    assert [j["direction"] for j in fine] == [j["direction"] for j in coarse]
    for c, f in zip(coarse, fine):
        if c["direction"] != "down":
            continue
        ratio = c["landing_tip_error"] / f["landing_tip_error"]
        assert 3.0 <= ratio <= 5.5, (c["landing_tip_error"], f["landing_tip_error"])
        # a down-jump lands on the piece below the one it left
        assert f["landing_piece"] == c["landing_piece"]
    # the landing pieces are the ones the reference predicts: 1, 2, 3 going up, 2, 1, 0 going down
    assert [j["landing_piece"] for j in fine] == [1, 2, 3, 2, 1, 0]
    check = reference_check(path, branch, fine)
    assert check.consistent, check.to_dict()
    assert [e.to_piece for e in check.expected] == [1, 2, 3, 2, 1, 0]


# ---------------------------------------------------------------------------------------------
# items 8c / 8d: expected jumps from the stable pieces; distinct folds


def _fold(alpha, kind):
    return types.SimpleNamespace(alpha=alpha, kind=kind)


def _piece(index, lo, hi, lower=None, upper=None):
    return types.SimpleNamespace(index=index, alpha_min=lo, alpha_max=hi, lower_fold=lower, upper_fold=upper)


def test_expected_jumps_follow_the_stable_pieces_not_the_fold_list():
    """Folds alternate upper/lower, but the part of the branch past the second lower fold is
    unstable (no third stable piece): an up-ramp past the second upper fold has no stable state
    to land on in the computed branch, so the ideal ramp stops predicting there. The old rule
    (alternating folds, stable pieces assumed between them) predicted two down-jumps back."""
    u1, l1, u2, l2 = _fold(100.0, "upper"), _fold(80.0, "lower"), _fold(150.0, "upper"), _fold(140.0, "lower")
    branch = types.SimpleNamespace(folds=[u1, l1, u2, l2],
                                   stable_pieces=[_piece(0, 0.0, 100.0, None, u1), _piece(1, 80.0, 150.0, l1, u2)])
    exp = predict_jumps([0.0, 200.0, 0.0], branch)
    assert [(e.direction, e.alpha, e.from_piece, e.to_piece) for e in exp] == [("up", 100.0, 0, 1), ("up", 150.0, 1, None)]
    assert expected_jumps([0.0, 200.0, 0.0], branch) == [("up", 100.0), ("up", 150.0)]
    # down into the bistable range and up again: the down-jump at 80 happens only below it
    assert expected_jumps([0.0, 120.0, 90.0, 120.0, 0.0], branch) == [("up", 100.0), ("down", 80.0)]


def _jump(direction, alpha):
    row = {"alpha": alpha, "clamp_curvature": 0.0, "tip_x": 0.0, "tip_y": 0.0, "tip_angle": 0.0}
    return {"direction": direction, "alpha": alpha, "bracket": [alpha, alpha], "deviation": 1.0,
            "before": dict(row), "after": dict(row)}


def test_each_jump_is_paired_with_a_distinct_fold():
    """Two up-jumps next to one upper fold: the old rule paired both with it. Now the second
    finds no unused fold of its kind nearby and is reported unmatched, and the reference check
    says so."""
    folds = [_fold(100.0, "upper"), _fold(80.0, "lower"), _fold(150.0, "upper"), _fold(140.0, "lower")]
    branch = types.SimpleNamespace(n=2.0, folds=folds, solutions_at=lambda alpha: [],
                                   stable_pieces=[_piece(0, 0.0, 100.0, None, folds[0]),
                                                  _piece(1, 80.0, 150.0, folds[1], folds[2]),
                                                  _piece(2, 140.0, 300.0, folds[3], None)])
    out = compare_jumps([_jump("up", 100.1), _jump("up", 100.3), _jump("up", 150.2)], folds, n=2.0, branch=branch)
    assert [j["reference_alpha"] for j in out] == [100.0, None, 150.0]
    assert [j["reference_matched"] for j in out] == [True, False, True]
    check = reference_check([0.0, 200.0], branch, out)
    assert not check.consistent and check.unmatched == [1]
    assert "match no reference fold" in check.message()


# ---------------------------------------------------------------------------------------------
# issue 11: Richardson in the library, tested


def test_richardson_extrapolation_removes_the_second_order_error():
    """Fold alpha_N = alpha + c2 h^2 + c4 h^4 + ...: extrapolating from N and 2N cancels c2 h^2,
    leaving ~c4 h^4 / 4 against e_2N ~ c2 h^2 / 4, a ratio ~ c2 / (c4 h^2) that grows fourfold
    per halving of h (measured 28 at N = 20/40 and 115 at N = 40/80, n = 2). Asserted: at
    N = 40/80 the extrapolated fold is > 30 times closer than the 2N ramp's, and the extrapolated
    error itself converges at fourth order (16 per halving, band 2^3.5..2^4.5). The bisection
    width (1e-6 x RICHARDSON_LOCALISATION relative, x 5/3 through the extrapolation) is < 1e-7,
    5 % of the smallest extrapolated error."""
    path = (0.0, 300.0, 0.0)
    branch = reference_branch_for(path, 2)
    params = richardson_params(RampParams(path=path, step=5.0))
    assert params.fold_tol == pytest.approx(1e-7)
    errors = {}
    fine_jumps = None
    for n_seg in (20, 40):
        coarse = fine_jumps if fine_jumps is not None else compare_jumps(
            run_ramp(2, n_seg, params).jumps, branch.folds, n=2, branch=branch)
        rich = richardson_ramp(2, n_seg, params, coarse)
        assert rich.success, rich.message
        fine_jumps = compare_jumps(rich.fine.jumps, branch.folds, n=2, branch=branch)
        errors[n_seg] = [j["richardson_relative_error"] for j in rich.jumps]
        if n_seg == 40:
            for r, f in zip(rich.jumps, fine_jumps):
                assert r["richardson_relative_error"] < f["relative_error"] / 30.0, (r, f)
    for e20, e40 in zip(errors[20], errors[40]):
        assert 2**3.5 <= e20 / e40 <= 2**4.5, (e20, e40)


# ---------------------------------------------------------------------------------------------
# the command: a small scenario

def _scen(tmp_path, *, name="t-robust", n=2, segments=20, path="[0.0, 200.0, 0.0]", step=10.0,
          extra="", compare=True, fname="s.toml") -> Path:
    p = tmp_path / fname
    p.write_text(
        f"name = {json.dumps(name)}\n[rod]\nn = {n}\nsegments = {segments}\n[load]\npath = {path}\nstep = {step}\n"
        f"{extra}[reference]\ncompare = {str(compare).lower()}\n[output]\nrerun = false\nfigures = false\n"
    )
    return p


def _one_error_line(err: str) -> str:
    err = err.strip()
    assert err.startswith("drod: error:"), err
    assert "\n" not in err and "Traceback" not in err, err
    return err


def _interrupt_after(monkeypatch, k):
    return interrupt_ramps(monkeypatch, k)[0]


def test_resume_refuses_a_run_made_with_other_numerics(tmp_path, monkeypatch, capsys):
    """--richardson localises the folds ten times finer: resuming a plain run with it (or the
    reverse) would mix localisation widths in one result. It is part of the fingerprint now."""
    import drod.ramp as api

    scen = _scen(tmp_path, compare=False)
    out = tmp_path / "o"
    real = _interrupt_after(monkeypatch, 5)
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 130
    monkeypatch.setattr(api, "run_ramp", real)
    capsys.readouterr()
    assert main(["ramp", str(scen), "--out", str(out), "--quiet", "--resume", "--richardson"]) == 2
    assert "different" in _one_error_line(capsys.readouterr().err)


def test_richardson_option_writes_extrapolated_folds(tmp_path):
    out = tmp_path / "o"
    assert main(["ramp", str(_scen(tmp_path, segments=20)), "--out", str(out), "--quiet", "--richardson"]) == 0
    jumps = json.loads((out / "jumps.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert [j["direction"] for j in jumps] == ["up", "down"]
    for j in jumps:
        # extrapolated from N = 20 and 40: closer than either (see the library test above)
        assert j["richardson_relative_error"] < j["relative_error"] / 4
    assert summary["numerics"]["fold_tol"] == pytest.approx(1e-7)
    assert summary["richardson"]["segments_fine"] == 40 and summary["richardson_wall_s"] > 0


def test_resumed_totals_equal_the_uninterrupted_ones(tmp_path, monkeypatch):
    """After a resume, summary.json counted only the resumed part (436 relaxations against 866
    for an uninterrupted run); the checkpoint now carries the totals."""
    import drod.ramp as api

    scen = _scen(tmp_path, compare=False)
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["ramp", str(scen), "--out", str(full), "--quiet"]) == 0
    n_rows = len(list(csv.DictReader((full / "equilibria.csv").open())))
    real = _interrupt_after(monkeypatch, 2 * n_rows // 3)
    assert main(["ramp", str(scen), "--out", str(part), "--quiet"]) == 130
    monkeypatch.setattr(api, "run_ramp", real)
    assert main(["ramp", str(scen), "--out", str(part), "--quiet", "--resume"]) == 0
    a = json.loads((full / "summary.json").read_text())["totals"]
    b = json.loads((part / "summary.json").read_text())["totals"]
    assert a == b


# ---------------------------------------------------------------------------------------------
# hangs and unbounded work: refused in advance, one line, exit 2, within seconds

def _drod(*argv, timeout=60.0, stdin=None):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parent.parent) + os.pathsep + env.get("PYTHONPATH", "")
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", "import sys; from drod.cli.main import main; sys.exit(main())", *argv],
                       capture_output=True, text=True, timeout=timeout, env=env)
    return p, time.perf_counter() - t


@pytest.mark.parametrize(
    "kind", ["fold_tol", "step", "path"],
)
def test_unbounded_ramps_are_refused_in_advance(tmp_path, kind):
    """Each of these ran past 2 minutes with no output when not on a terminal."""
    scen = {
        "fold_tol": _scen(tmp_path, extra="[detect]\nfold_tol = 1e-16\n"),  # bisection below one ulp
        "step": _scen(tmp_path, step=1e-12),  # 4e14 equilibria
        "path": _scen(tmp_path, path="[0.0, 1e9]", step=2.0),  # 5e8 equilibria, CSV without bound
    }[kind]
    p, wall = _drod("ramp", str(scen), "--out", str(tmp_path / "o"))
    assert p.returncode == 2, p.stderr
    err = _one_error_line(p.stderr)
    assert str(scen) in err and ("fold_tol" in err or "load.step" in err)
    assert wall < 30.0  # python + imports take a few seconds on a loaded machine; the hang took > 120 s
    assert not (tmp_path / "o").exists()


def test_relax_with_an_unbounded_ramp_is_refused(tmp_path):
    # (without --allow-coarse the rod is refused first as too coarse: tests/test_der_guards.py)
    p, wall = _drod("relax", "--n", "2", "--alpha", "1e9", "--segments", "100", "--allow-coarse")
    assert p.returncode == 2 and "--alpha-step" in _one_error_line(p.stderr)
    assert wall < 30.0


# ---------------------------------------------------------------------------------------------
# tracebacks instead of one line

def test_out_that_is_a_file_or_under_one_is_one_line(tmp_path, capsys):
    scen = _scen(tmp_path, compare=False)
    f = tmp_path / "afile"
    f.write_text("user data\n")
    for out in (f, f / "sub"):
        assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 2
        assert "is a file" in _one_error_line(capsys.readouterr().err)
    assert f.read_text() == "user data\n"


def test_out_on_an_unwritable_file_system_is_one_line(tmp_path, capsys):
    scen = _scen(tmp_path, compare=False)
    # /proc refuses new directories even to root
    assert main(["ramp", str(scen), "--out", "/proc/drod-robust-test", "--quiet"]) == 2
    assert "cannot create output directory" in _one_error_line(capsys.readouterr().err)


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file modes (CI runs as root); /proc case above covers it")
def test_out_in_a_read_only_directory_is_one_line(tmp_path, capsys):
    scen = _scen(tmp_path, compare=False)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert main(["ramp", str(scen), "--out", str(ro / "o"), "--quiet"]) == 2
        _one_error_line(capsys.readouterr().err)
        ro2 = tmp_path / "ro2"
        ro2.mkdir()
        ro2.chmod(0o500)
        assert main(["ramp", str(scen), "--out", str(ro2), "--quiet"]) == 2
        assert "cannot write" in _one_error_line(capsys.readouterr().err)
    finally:
        ro.chmod(0o700)
        (tmp_path / "ro2").chmod(0o700)


@pytest.fixture(scope="module")
def interrupted_dir(tmp_path_factory):
    """An interrupted run: a checkpoint and the CSV of 5 equilibria."""
    tmp = tmp_path_factory.mktemp("interrupted")
    scen = _scen(tmp, compare=False)
    out = tmp / "o"
    mp = pytest.MonkeyPatch()
    try:
        _interrupt_after(mp, 5)
        assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 130
    finally:
        mp.undo()
    return scen, out


def _corrupt(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "random":
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif how == "missing_key":
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files if k != "phi"}
        np.savez(path.with_name("x.npz"), **arrays)
        os.replace(path.with_name("x.npz"), path)
    elif how == "pickled":  # an object array: np.load(allow_pickle=False) refuses it
        np.savez(path.with_name("x.npz"), meta=np.array([{"a": 1}], dtype=object), phi=np.zeros(3))
        os.replace(path.with_name("x.npz"), path)


@pytest.mark.parametrize("how", ["truncated", "empty", "random", "missing_key", "pickled"])
def test_corrupt_checkpoint_is_one_line(interrupted_dir, tmp_path, capsys, how):
    import shutil

    scen, src = interrupted_dir
    out = tmp_path / "o"
    shutil.copytree(src, out)
    _corrupt(out / "checkpoint.npz", how)
    assert main(["ramp", str(scen), "--out", str(out), "--quiet", "--resume"]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert "checkpoint" in err and "allow_pickle" not in err
    assert (out / "checkpoint.npz").exists()  # nothing removed: the user may still want it


def test_binary_scenario_names_the_file(tmp_path, capsys):
    p = tmp_path / "bin.toml"
    p.write_bytes(bytes(range(256)) * 4)
    assert main(["ramp", str(p), "--quiet"]) == 2
    assert str(p) in _one_error_line(capsys.readouterr().err)


def test_bad_method_names_file_and_key(tmp_path, capsys):
    p = _scen(tmp_path, extra="[relax]\nmethod = 'magic'\n")
    assert main(["ramp", str(p), "--quiet", "--out", str(tmp_path / "o")]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert str(p) in err and "relax.method" in err and "preconditioned" in err


def test_closed_pipe_exits_quietly():
    """drod relax ... | head: the reader is gone before drod writes."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parent.parent) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from drod.cli.main import main; sys.exit(main())",
         "relax", "--n", "2", "--alpha", "10", "--segments", "20"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
    )
    proc.stdout.close()  # closed before drod writes (it imports warp and relaxes first)
    _, err = proc.communicate(timeout=120)
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()
    assert proc.returncode == 141


# ---------------------------------------------------------------------------------------------
# shared and stale output

def test_second_run_into_a_held_directory_refuses(tmp_path, capsys):
    from drod.cli.outdir import claim

    scen = _scen(tmp_path, compare=False)
    out = tmp_path / "o"
    # another run holding the directory (issue 19: the one guard of every command, drod.cli.outdir,
    # holds the lock now, not RunDirectory)
    holder = claim(out, command="ramp", arguments={})
    try:
        assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 2
        err = _one_error_line(capsys.readouterr().err)
        assert "in use by another drod run" in err and f"pid {os.getpid()}" in err
        assert main(["ramp", str(scen), "--out", str(out), "--quiet", "--resume"]) == 2
    finally:
        holder.release()
    # released (and the directory it made, empty, removed): the next run goes ahead; so does one
    # after a stale lock file from a dead process
    out.mkdir(exist_ok=True)
    (out / ".drod.lock").write_text("999999999\n")
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 0


@pytest.mark.parametrize("name", ["/tmp/drod-robust-x", "../../drod-robust-x", "..", "a/b"])
def test_scenario_name_cannot_leave_out(tmp_path, capsys, monkeypatch, name):
    """The name becomes out/<name>, which a fresh run clears of drod's files: "/tmp/x" and
    "../../x" wrote (and deleted) outside out/. Rejected with one line; nothing is written."""
    work = tmp_path / "w" / "v"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    scen = _scen(tmp_path, name=name, compare=False)
    assert main(["ramp", str(scen), "--quiet"]) == 2
    assert "name" in _one_error_line(capsys.readouterr().err)
    # out/../../drod-robust-x is tmp_path/w/drod-robust-x
    assert not Path("/tmp/drod-robust-x").exists() and not (tmp_path / "w" / "drod-robust-x").exists()
    assert not (work / "out").exists()


def test_fresh_run_clears_drods_stale_files_only(tmp_path):
    scen = _scen(tmp_path, compare=False)
    out = tmp_path / "o"
    out.mkdir()
    for stale in ("ramp.png", "ramp.rrd", "ramp-resumed-7.rrd", "summary.json", "checkpoint.npz"):
        (out / stale).write_text("stale")
    (out / "notes.txt").write_text("mine")
    (out / "ramp-notes.rrd.bak").write_text("mine too")
    # drod's files with no run manifest: an earlier run's results, replaced only when asked (issue 19)
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 2
    assert main(["ramp", str(scen), "--out", str(out), "--quiet", "--force"]) == 0
    for stale in ("ramp.png", "ramp.rrd", "ramp-resumed-7.rrd"):
        assert not (out / stale).exists(), stale  # figures and recordings are off in this scenario
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"
    assert (out / "notes.txt").read_text() == "mine" and (out / "ramp-notes.rrd.bak").read_text() == "mine too"


def test_resume_without_a_checkpoint_creates_nothing(tmp_path, capsys):
    out = tmp_path / "none" / "deeper"
    assert main(["ramp", str(_scen(tmp_path, compare=False)), "--out", str(out), "--resume"]) == 2
    assert "cannot resume" in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "none").exists()


def test_an_internal_error_is_one_line_not_a_traceback(tmp_path, capsys, monkeypatch):
    """A bug anywhere below the command (here: the engine raising) gives one line and exit 70;
    DROD_TRACEBACK=1 gives the traceback back to whoever debugs it."""
    import drod.ramp as api

    def broken(*a, **k):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(api, "run_ramp", broken)
    scen = _scen(tmp_path, compare=False)
    assert main(["ramp", str(scen), "--out", str(tmp_path / "o"), "--quiet"]) == 70
    err = capsys.readouterr().err.strip()
    assert err.startswith("drod: internal error: ZeroDivisionError") and "\n" not in err
    monkeypatch.setenv("DROD_TRACEBACK", "1")
    with pytest.raises(ZeroDivisionError):
        main(["ramp", str(scen), "--out", str(tmp_path / "o"), "--quiet"])


def test_unresolved_rod_is_refused_before_any_output(tmp_path, capsys):
    """n = 4 on 4 segments printed "no jumps" and exit 0; now one line naming the segments
    needed, before the output directory is made or the reference computed."""
    scen = _scen(tmp_path, n=4, segments=4, path="[0.0, 1000.0, 0.0]")
    assert main(["ramp", str(scen), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert "too coarse" in err and "rod.segments" in err and str(scen) in err
    assert not (tmp_path / "o").exists()
