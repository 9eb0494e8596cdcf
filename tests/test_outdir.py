"""Issue 19, the commands: one output-directory guard for every command that writes, checked
before any work; up-front cost checks; Ctrl-C and kill -9 of ``drod folds``; ``drod continue`` at
small n; a ramp whose jumps disagree with the reference; checkpoints and stores of other code.
Each test here failed on the code before (the failure is noted in its docstring)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drod.cli import main
from drod.cli.outdir import LOCK_NAME, MANIFEST_NAME, claim

ROOT = Path(__file__).resolve().parent.parent


def _one_error_line(err: str) -> str:
    err = err.strip()
    assert err.startswith("drod: error:"), err
    assert "\n" not in err and "Traceback" not in err, err
    return err


def _scen(tmp_path, *, name="t-outdir", n=2, segments=20, path="[0.0, 200.0, 0.0]", step=10.0, extra="",
          compare=False, fname="s.toml") -> Path:
    p = tmp_path / fname
    p.write_text(
        f"name = {json.dumps(name)}\n[rod]\nn = {n}\nsegments = {segments}\n[load]\npath = {path}\nstep = {step}\n"
        f"{extra}[reference]\ncompare = {str(compare).lower()}\n[output]\nrerun = false\nfigures = false\n")
    return p


def _centreline(tmp_path) -> Path:
    src = tmp_path / "c.csv"
    t = np.linspace(0.0, 1.0, 50)
    np.savetxt(src, np.stack([300 + 100 * t, 100 + 400 * t], axis=1), delimiter=",", header="x,y", comments="",
               fmt="%.3f")
    return src


class _Work:
    """Stands in for a command's computation: records that it was reached."""

    def __init__(self):
        self.calls = 0

    def __call__(self, *a, **k):
        self.calls += 1
        raise AssertionError("the computation was reached")


def _command(name, tmp_path, monkeypatch):
    """argv (without --out) of ``drod <name>`` and the monitor of its computation."""
    work = _Work()
    if name == "ramp":
        import drod.ramp as api

        monkeypatch.setattr(api, "run_ramp", work)
        return ["ramp", str(_scen(tmp_path)), "--quiet"], work
    if name == "continue":
        import drod.reference as ref

        monkeypatch.setattr(ref, "compute_branch", work)
        return ["continue", "--n", "2", "--alpha-max", "50"], work
    if name == "folds":
        import drod.reference.foldmap as fm

        monkeypatch.setattr(fm, "compute_fold_map", work)
        return ["folds", "--n-min", "1.4", "--n-max", "1.6", "--workers", "1", "--quiet"], work
    if name == "fit":
        import drod.fit as fit

        monkeypatch.setattr(fit, "fit_centreline", work)
        monkeypatch.setattr(fit, "read_centreline_csv", work)
        return ["fit", str(_centreline(tmp_path)), "--n", "2", "--quiet"], work
    if name == "fit-series":
        import drod.fit.series as series

        monkeypatch.setattr(series, "fit_series", work)
        csv = _centreline(tmp_path)
        toml = tmp_path / "series.toml"
        toml.write_text(f'density = 1240\n[[photo]]\nfile = "{csv.name}"\nn = 2\nlength_mm = 600\n'
                        'diameter_mm = 1.75\n')
        return ["fit-series", str(toml), "--quiet"], work
    if name == "relax":
        import drod.ramp as api

        monkeypatch.setattr(api, "relax_from_rest", work)
        return ["relax", "--n", "2", "--alpha", "10", "--segments", "20"], work
    raise KeyError(name)


COMMANDS = ["ramp", "continue", "folds", "fit", "fit-series", "relax"]


# ---------------------------------------------------------------------------------------------
# the hostile --out cases, every command: refused before any work, one line, exit 2


@pytest.mark.parametrize("cmd", COMMANDS)
def test_out_that_is_a_file_is_refused_before_any_work(cmd, tmp_path, monkeypatch, capsys):
    """Before: fit, folds and continue computed first (a minute), then failed with exit 1."""
    argv, work = _command(cmd, tmp_path, monkeypatch)
    f = tmp_path / "afile"
    f.write_text("user data\n")
    for out in (f, f / "sub"):
        assert main(argv + ["--out", str(out)]) == 2
        assert "is a file" in _one_error_line(capsys.readouterr().err)
    assert work.calls == 0 and f.read_text() == "user data\n"


def _read_only_dir(tmp_path) -> Path:
    """A directory this process cannot write: chmod 0500 for a user; for root (which ignores file
    modes) /sys, mounted read-only in containers. Skips when neither holds."""
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        return ro
    probe = Path("/sys") / f".drod-probe-{os.getpid()}"
    try:
        probe.open("w").close()
    except OSError:
        return Path("/sys")
    probe.unlink()
    pytest.skip("running as root and /sys is writable: no read-only directory to test with")


@pytest.mark.parametrize("cmd", COMMANDS)
def test_read_only_out_is_refused_before_any_work(cmd, tmp_path, monkeypatch, capsys):
    argv, work = _command(cmd, tmp_path, monkeypatch)
    ro = _read_only_dir(tmp_path)
    try:
        assert main(argv + ["--out", str(ro)]) == 2
        assert "cannot write to output directory" in _one_error_line(capsys.readouterr().err)
        # /proc refuses new directories even to root
        assert main(argv + ["--out", "/proc/drod-outdir-test"]) == 2
        assert "cannot create output directory" in _one_error_line(capsys.readouterr().err)
    finally:
        if ro.is_relative_to(tmp_path):
            ro.chmod(0o700)
    assert work.calls == 0


@pytest.mark.parametrize("cmd", COMMANDS)
def test_busy_out_is_refused_before_any_work(cmd, tmp_path, monkeypatch, capsys):
    """Before: two fits (or two fold maps) into one directory silently overwrote each other."""
    argv, work = _command(cmd, tmp_path, monkeypatch)
    out = tmp_path / "o"
    holder = claim(out, command="other", arguments={})  # another run holding the directory
    try:
        assert main(argv + ["--out", str(out)]) == 2
        err = _one_error_line(capsys.readouterr().err)
        assert "in use by another drod run" in err and f"pid {os.getpid()}" in err
        assert main(argv + ["--out", str(out), "--force"]) == 2  # --force never breaks a live lock
    finally:
        holder.release()
    assert work.calls == 0


def test_lock_of_a_killed_run_does_not_block(tmp_path, capsys, monkeypatch):
    """A holder in another process: busy while it lives; after kill -9 its lock file stays and
    the next run goes ahead (the kernel released the flock)."""
    out = tmp_path / "o"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    code = ("import sys, time; from drod.cli.outdir import claim; claim(sys.argv[1], command='continue', "
            "arguments={}); print('held', flush=True); time.sleep(120)")
    p = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout.readline().strip() == "held"
        argv, work = _command("continue", tmp_path, monkeypatch)
        assert main(argv + ["--out", str(out)]) == 2
        assert f"pid {p.pid}" in _one_error_line(capsys.readouterr().err)
    finally:
        p.kill()
        p.wait()
    assert (out / LOCK_NAME).exists()
    c = claim(out, command="continue", arguments={}, force=True)
    c.release()


# ---------------------------------------------------------------------------------------------
# another run's results: refused unless --force (or a matching --resume)


def test_another_runs_results_are_refused_unless_forced(tmp_path, capsys):
    """Before: a second `drod continue` with other arguments overwrote the first's results."""
    out = tmp_path / "o"
    assert main(["continue", "--n", "2", "--alpha-max", "50", "--out", str(out)]) == 0
    first = (out / "branch.csv").read_text()
    capsys.readouterr()
    assert main(["continue", "--n", "3", "--alpha-max", "50", "--out", str(out)]) == 2
    assert "different run" in _one_error_line(capsys.readouterr().err)
    assert (out / "branch.csv").read_text() == first
    assert main(["folds", "--n-min", "1.4", "--n-max", "1.6", "--out", str(out), "--quiet"]) == 2
    assert "drod continue" in _one_error_line(capsys.readouterr().err)
    assert main(["continue", "--n", "2", "--alpha-max", "50", "--out", str(out)]) == 0  # the same run again
    assert main(["continue", "--n", "3", "--alpha-max", "50", "--out", str(out), "--force"]) == 0
    assert (out / "branch.csv").read_text() != first
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    assert manifest["command"] == "continue" and manifest["arguments"] == {"n": 3.0, "alpha_max": 50.0}


def test_results_without_a_manifest_are_refused_unless_forced(tmp_path, capsys, monkeypatch):
    argv, work = _command("continue", tmp_path, monkeypatch)
    out = tmp_path / "o"
    out.mkdir()
    (out / "branch.csv").write_text("an earlier run's\n")
    assert main(argv + ["--out", str(out)]) == 2
    assert "no run manifest" in _one_error_line(capsys.readouterr().err)
    assert (out / "branch.csv").read_text() == "an earlier run's\n" and work.calls == 0


def test_same_scenario_name_does_not_delete_the_others_results(tmp_path, capsys, monkeypatch):
    """Two scenarios named alike share out/<name>. Before: the second run deleted the first's
    results, figure and recording (exit 0); now it is refused (exit 2) and nothing is touched."""
    monkeypatch.chdir(tmp_path)
    a = _scen(tmp_path, name="same", fname="a.toml")
    b = _scen(tmp_path, name="same", n=2.5, segments=30, path="[0.0, 100.0]", fname="b.toml")
    assert main(["ramp", str(a), "--quiet"]) == 0
    out = tmp_path / "out" / "same"
    (out / "ramp.png").write_text("the first run's figure")  # figures and recordings are off here
    (out / "ramp.rrd").write_text("the first run's recording")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.name != LOCK_NAME}
    capsys.readouterr()
    assert main(["ramp", str(b), "--quiet"]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert "different run" in err and "--force" in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != LOCK_NAME} == before
    assert main(["ramp", str(a), "--quiet"]) == 0  # its own scenario again: fine
    assert main(["ramp", str(b), "--quiet", "--force"]) == 0
    assert json.loads((out / "summary.json").read_text())["scenario"]["rod"]["n"] == 2.5


def test_a_refused_run_leaves_no_directory(tmp_path, capsys):
    out = tmp_path / "new"
    assert main(["continue", "--n", "2", "--alpha-max", "1e9", "--out", str(out)]) == 2
    assert not out.exists()
    # claimed, then the computation failed: the empty directory (lock, manifest) is removed
    c = claim(out, command="continue", arguments={})
    c.release()
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# what cannot finish: refused up front, one line naming the limit and the flag


@pytest.mark.parametrize("argv, words", [
    # before: grew past 1.8 GB
    (["folds", "--n-min", "1", "--n-max", "3", "--seed-spacing", "1e-6"], ["seeds", "raise --seed-spacing"]),
    # before: refused after 46 s (every seed computed first)
    (["folds", "--n-min", "1", "--n-max", "1000"], ["Chebyshev", "lower --n-max to at most 11.9"]),
    # before: accepted, 17.7 s and 2.5 GB
    (["relax", "--n", "2", "--alpha", "10", "--segments", "10000000"], ["--segments", "1000000", "MAX_SEGMENTS"]),
    # before: suggested ReferenceParams(n_nodes=...), which the command line cannot reach
    (["continue", "--n", "20"], ["lower --n", "not settable from the command line"]),
])
def test_what_cannot_finish_is_refused_before_any_work(argv, words, tmp_path, monkeypatch, capsys):
    _, work = _command(argv[0], tmp_path, monkeypatch)
    out = tmp_path / "o"
    assert main(argv + ["--out", str(out)]) == 2
    err = _one_error_line(capsys.readouterr().err)
    for w in words:
        assert w in err, (w, err)
    assert work.calls == 0 and not out.exists()


def test_fit_reference_beyond_the_cap_names_a_flag_not_the_python_api(tmp_path, monkeypatch, capsys):
    """Before: drod fit --n 20 ran, then refused with the Python API's advice
    'set ReferenceParams(n_nodes=...)', which a command-line user cannot reach."""
    argv, work = _command("fit", tmp_path, monkeypatch)
    argv[argv.index("--n") + 1] = "20"
    assert main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert "lower --n" in err and "ReferenceParams(n_nodes=...) explicitly" not in err
    assert work.calls == 0


def test_ramp_reference_beyond_the_cap_names_the_scenario_keys(tmp_path, monkeypatch, capsys):
    import drod.ramp.check as check

    work = _Work()
    monkeypatch.setattr(check, "reference_branch_for", work)
    scen = tmp_path / "big.toml"
    scen.write_text("name = 'big'\n[rod]\nn = 2\nsegments = 100\nallow_coarse = true\n[load]\npath = [0.0, 2e5]\n"
                    "step = 100.0\n[output]\nrerun = false\nfigures = false\n")
    assert main(["ramp", str(scen), "--out", str(tmp_path / "o"), "--quiet", "--no-rerun"]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert "compare = false" in err and "ReferenceParams(n_nodes=...))" in err and str(scen) in err
    assert work.calls == 0


def test_fold_map_library_refuses_an_unresolvable_window_up_front(tmp_path):
    from drod.reference.foldmap import compute_fold_map

    with pytest.raises(ValueError, match="lower n_max"):
        compute_fold_map(1.0, 1000.0, store=tmp_path / "w")
    assert not (tmp_path / "w").exists()


# ---------------------------------------------------------------------------------------------
# drod folds: Ctrl-C and kill -9


def _children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie has ended (it waits only for its parent to reap it)


def _start_folds(out: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # the child starts with Python's own SIGINT handler, as from a terminal, whatever this test
    # process inherited: a shell's background job ignores SIGINT, and an ignored signal stays
    # ignored across exec (the run then finished with exit 0 and this test failed when the suite
    # itself ran in the background)
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from drod.cli.main import main; sys.exit(main())")
    p = subprocess.Popen([sys.executable, "-c", code, "folds", "--n-min", "1.2", "--n-max", "4", "--workers", "2",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         start_new_session=True)  # its own process group, as a terminal's job
    t = time.monotonic()
    while len(_children(p.pid)) < 2 and p.poll() is None and time.monotonic() - t < 60:
        time.sleep(0.1)
    if len(_children(p.pid)) < 2:
        _kill_all(p, _children(p.pid))
        raise AssertionError("the fold map's workers never started")
    return p


def _wait_gone(pids, timeout=10.0) -> list[int]:
    t = time.monotonic()
    while any(_alive(q) for q in pids) and time.monotonic() - t < timeout:
        time.sleep(0.1)
    return [q for q in pids if _alive(q)]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc for the worker processes")
def test_folds_ctrl_c_is_one_line_and_exit_130(tmp_path):
    """Before: a 23-line traceback of the idle worker (measured: SIGINT 0.5 s after the last seed
    of --n-min 1.4 --n-max 1.6), since the terminal's SIGINT reaches every worker."""
    p = _start_folds(tmp_path / "o")
    workers = _children(p.pid)
    try:
        _interrupt_and_check(p, workers, tmp_path)
    finally:  # whatever the outcome, nothing is left running
        _kill_all(p, workers)


def _kill_all(p, workers) -> None:
    for q in [p.pid, *workers]:
        if _alive(q):
            os.kill(q, signal.SIGKILL)
    p.wait()


def _interrupt_and_check(p, workers, tmp_path) -> None:
    def ignores_sigint(q):
        ign = int(next(x for x in Path(f"/proc/{q}/status").read_text().splitlines()
                       if x.startswith("SigIgn:")).split()[1], 16)
        return bool(ign & (1 << (signal.SIGINT - 1)))

    for q in workers:  # the mechanism: a worker ignores SIGINT (an idle one printed its traceback)
        t = time.monotonic()  # its initializer runs just after the fork: give it time on a loaded machine
        while not ignores_sigint(q) and time.monotonic() - t < 10.0:
            time.sleep(0.05)
        assert ignores_sigint(q), f"worker {q} does not ignore SIGINT"
    time.sleep(1.0)  # into the seeds' work
    os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C does: SIGINT to the whole foreground group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err.strip().startswith("drod: interrupted") and "\n" not in err.strip() and "Traceback" not in err, err
    assert "--resume" in err
    assert _wait_gone(workers) == []
    assert (tmp_path / "o" / "work" / "meta.json").exists()  # resumable: the store is kept


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc for the worker processes")
def test_folds_workers_die_with_a_killed_main_process(tmp_path):
    """Before: kill -9 of the main process left its workers running indefinitely."""
    p = _start_folds(tmp_path / "o")
    workers = _children(p.pid)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    left = _wait_gone(workers)
    _kill_all(p, workers)  # do not leave them behind whatever the outcome
    assert left == []


# ---------------------------------------------------------------------------------------------
# drod continue at small n


def test_continue_at_small_n_writes_points_within_the_range(tmp_path, capsys):
    """n = 0.01: before, alpha_max = 25 n^3 = 2.5e-5, two points, the second at alpha = 0.35,
    outside the range. Now the range is that of n = 1 (alpha up to 25) and only points inside it
    are written."""
    out = tmp_path / "o"
    assert main(["continue", "--n", "0.01", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "branch.csv").open()))
    alpha = [float(r["alpha"]) for r in rows]
    assert len(alpha) >= 5 and all(0.0 <= a <= 25.0 for a in alpha)
    assert alpha[-1] > 10.0  # the range is covered, not stopped at its start
    assert "alpha in [0, 25]" in capsys.readouterr().out
    # an explicit range: the same rule (nothing past it is written)
    assert main(["continue", "--n", "2", "--alpha-max", "50", "--out", str(tmp_path / "p")]) == 0
    rows = list(csv.DictReader((tmp_path / "p" / "branch.csv").open()))
    assert all(0.0 <= float(r["alpha"]) <= 50.0 for r in rows)


# ---------------------------------------------------------------------------------------------
# item 5: checkpoints and stores written by other code


def test_resume_refuses_a_checkpoint_of_other_code(tmp_path, monkeypatch, capsys):
    """Before: a checkpoint carried no versions and resumed whatever code wrote it."""
    import drod.cli.ramp as cli_ramp
    import drod.ramp as api
    from helpers import interrupt_ramps

    scen = _scen(tmp_path)
    out = tmp_path / "o"
    real, _ = interrupt_ramps(monkeypatch, 5)
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 130
    monkeypatch.setattr(api, "run_ramp", real)
    ours = cli_ramp.code_versions()
    monkeypatch.setattr(cli_ramp, "code_versions", lambda: {**ours, "warp": "0.0.1"})
    capsys.readouterr()
    assert main(["ramp", str(scen), "--out", str(out), "--quiet", "--resume"]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert f"warp {ours['warp']}" in err and "warp 0.0.1" in err and "without --resume" in err
    monkeypatch.setattr(cli_ramp, "code_versions", lambda: ours)
    assert main(["ramp", str(scen), "--out", str(out), "--quiet", "--resume"]) == 0


def test_the_source_digest_changes_with_the_code(tmp_path):
    """drod's version number is fixed between releases: the checkpoints' provenance also carries a
    digest of the source, which any edit of a module changes."""
    import shutil
    from pathlib import Path

    import drod
    from drod.status import code_versions, source_digest, tree_digest

    root = Path(drod.__file__).resolve().parent
    copy = tmp_path / "drod"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert source_digest() == code_versions()["source"]  # cached once per process: the code it imported
    assert tree_digest(copy) == tree_digest(root)
    mod = copy / "der" / "relax.py"
    mod.write_text(mod.read_text() + "\n# an edit\n")
    assert tree_digest(copy) != tree_digest(root)


@pytest.mark.parametrize("versions", [None, {"drod": "0.0.1", "warp": "1.0.0"}])
def test_fold_map_store_of_other_code_is_refused(tmp_path, versions):
    from drod.reference.foldmap import FoldMapParams, compute_fold_map

    store = tmp_path / "work"
    store.mkdir()
    import dataclasses

    meta = {"n_min": 1.4, "n_max": 1.6, "params": dataclasses.asdict(FoldMapParams())}
    if versions is not None:
        meta["versions"] = versions
    (store / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="was written by"):
        compute_fold_map(1.4, 1.6, store=store)
    assert sorted(p.name for p in store.iterdir()) == ["meta.json"]


def test_relax_out_writes_the_result(tmp_path, capsys):
    """drod relax --out (new: the hostile --out cases above apply to it as to every command)."""
    out = tmp_path / "r"
    assert main(["relax", "--n", "2", "--alpha", "10", "--segments", "20", "--out", str(out)]) == 0
    res = json.loads((out / "relax.json").read_text())
    assert res["status"] == "converged" and res["segments"] == 20
    rows = list(csv.DictReader((out / "phi.csv").open()))
    assert len(rows) == 20 and all(np.isfinite(float(r["phi"])) for r in rows)
    assert json.loads((out / MANIFEST_NAME).read_text())["command"] == "relax"
