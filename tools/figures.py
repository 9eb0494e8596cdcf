"""Regenerate every figure the README shows, from the CLI's own outputs.

    python tools/figures.py [--scratch DIR] [--docs DIR]

Runs the commands a user would run, into a scratch directory (default results/tmp/figures, which
git ignores), and copies the figures into docs/:

    drod ramp scenarios/quick.toml   -> ramp.png        -> docs/ramp-quick.png
                                        ramp.rrd        -> (the rerun viewer, headless) ->
                                                           docs/recording-step.png, docs/recording-snap.png
    drod continue --n 5              -> bifurcation.png -> docs/bifurcation-n5.png
                                        shapes.png      -> docs/shapes-n5.png
    drod ramp scenarios/n2-free-3d.toml -> ramp.png     -> docs/ramp-3d.png

The two recording screenshots are the real rerun viewer's (drod.ramp.recorder.viewer_screenshots:
the native viewer run headless on a software Vulkan driver, `apt-get install mesa-vulkan-drivers`),
1600 x 1000, dark theme: the step just before the up-jump, and frame 30 of 60 of that snap
(timeline snap1). About 60 s on one core (the n = 5 reference branch ~8 s, the quick ramp a few
seconds after Warp's one-off kernel compile, the viewer ~20 s, the 3D ramp ~7 s). Nothing here draws a figure
itself: what the README shows is exactly what the commands and the viewer draw.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (command line, output subdirectory, [(file the command writes, name in docs/)])
JOBS = (
    (["ramp", str(ROOT / "scenarios" / "quick.toml"), "--quiet"], "quick",
     [("ramp.png", "ramp-quick.png")]),
    (["continue", "--n", "5"], "continue-n5",
     [("bifurcation.png", "bifurcation-n5.png"), ("shapes.png", "shapes-n5.png")]),
    (["ramp", str(ROOT / "scenarios" / "n2-free-3d.toml"), "--quiet", "--no-rerun"], "n2-free-3d",
     [("ramp.png", "ramp-3d.png")]),
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scratch", type=Path, default=ROOT / "results" / "tmp" / "figures",
                    help="where the commands write their outputs (default results/tmp/figures)")
    ap.add_argument("--docs", type=Path, default=ROOT / "docs", help="where the README's figures go (default docs/)")
    args = ap.parse_args(argv)

    from drod.cli import main as drod

    args.docs.mkdir(parents=True, exist_ok=True)
    for cmd, sub, files in JOBS:
        out = args.scratch / sub
        if out.exists():
            shutil.rmtree(out)  # a fresh run, never a resumed or stale one
        t = time.perf_counter()
        code = drod(cmd + ["--out", str(out)])
        wall = time.perf_counter() - t
        if code != 0:
            print(f"figures: `drod {' '.join(cmd)}` failed (exit {code})", file=sys.stderr)
            return code
        for src, dst in files:
            shutil.copyfile(out / src, args.docs / dst)
            print(f"figures: {args.docs / dst}  <- drod {cmd[0]} ({wall:.1f} s)")
        if sub == "quick":
            code = _recording_screenshots(out, args.docs)
            if code != 0:
                return code
    return 0


def _recording_screenshots(run_dir: Path, docs: Path) -> int:
    """The quick ramp's recording in the real viewer: the step before the up-jump and the middle of
    that snap, whole window."""
    import json

    from drod.ramp.recorder import ViewerUnavailable, viewer_screenshots

    up = next(j for j in json.loads((run_dir / "jumps.json").read_text()) if j["direction"] == "up")
    shots = [("step", int(up["before"]["index"])), ("snap1", 30)]
    t = time.perf_counter()
    try:
        paths = viewer_screenshots(run_dir / "ramp.rrd", run_dir / "screenshots", shots)
    except ViewerUnavailable as exc:
        print(f"figures: the recording's screenshots need the rerun viewer: {exc}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t
    for (timeline, index), name in zip(shots, ("recording-step.png", "recording-snap.png")):
        shutil.copyfile(paths[(timeline, index, "window")], docs / name)
        print(f"figures: {docs / name}  <- the rerun viewer at {timeline} = {index} ({wall:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
