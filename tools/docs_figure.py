#!/usr/bin/env python3
"""The README's figure: the main job run once, and its tip drawn small from the bag it recorded.

    python tools/docs_figure.py                 # runs `flexjoint run` (10 s), writes docs/figures/main-job.png
    python tools/docs_figure.py --bag out/run_…/bag   # from a run you have

The run is the main job as `python3 dev.py run` runs it (the shipped config, lockstep), so the
figure is the same on any machine; only the file's bytes depend on the matplotlib build.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from flexjoint_ros.app.agg import pyplot
from flexjoint_ros.app.report import I_STAMP, I_UM, I_ZM, load_run, true_tip

OUT = Path(__file__).resolve().parent.parent / "docs" / "figures" / "main-job.png"


def draw(bag: Path, out: Path) -> None:
    run = load_run(bag)
    it = run.internals
    t = it[:, I_STAMP] - it[0, I_STAMP]
    joined = true_tip(run)
    if joined is None:
        sys.exit(f"{bag}: no plant/state to draw the true tip from")
    idx, tip = joined
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 2.8), dpi=100, layout="constrained")
    ax.plot(t, it[:, I_UM], color="0.6", lw=1.0, ls="--", label="set-point u_m")
    ax.plot(t, it[:, I_ZM][:, 0], color="tab:blue", lw=1.2, label="reference model y_m")
    ax.plot(t[idx], tip, color="tab:red", lw=0.9, label="true tip θ + α")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("tip angle (rad)")
    ax.set_title("python3 dev.py run: the shipped set-point demo, k = 5 1/s, τ = 10 ms", fontsize=9)
    fig.legend(fontsize=8, loc="outside lower center", ncol=3, frameon=False)
    ax.grid(alpha=0.3)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    print(f"wrote {out}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bag", type=Path, help="a recorded run's bag (default: run the main job now)")
    parser.add_argument("--out", type=Path, default=OUT, help=f"the figure (default: {OUT})")
    args = parser.parse_args()
    if args.bag is not None:
        draw(args.bag, args.out)
        return 0
    flexjoint = Path(sys.executable).with_name("flexjoint")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(flexjoint), "run", "--no-plots", "--quiet", "--out", f"{tmp}/run"]
        if subprocess.run(cmd, check=False).returncode != 0:
            sys.exit("the main job failed; see its output above")
        draw(Path(tmp) / "run" / "bag", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
