"""The wall-clock loop through late and bunched messages, filtered derivative against the observer:
prints figures, asserts nothing.

    python benchmarks/bench_jitter.py                 # the deterministic harness only (about 1 min)
    python benchmarks/bench_jitter.py --real 10       # and 10 real runs of each kind beside a busy process
    python benchmarks/bench_jitter.py --no-harness --shipped   # the shipped lockstep run with each source
    python benchmarks/bench_jitter.py --real 5 --write-docs    # and into docs/reference/faults.md
    python benchmarks/bench_jitter.py --no-harness --real 4 --busy 2   # beside two busy processes

**Harness** (``runtime/inject.run_jittered``, the shipped configuration free-running, seeded): every
message delayed ``base`` each way, and a ``fraction`` of them late by 2-10 ms more (the ones behind
come bunched); or the plant's own ticks late by 2-10 ms at a tenth of its samples (it skips the
samples between, and the controller catches up over them); or the commands 3 or 5 ms later than the
samples (the way back longer than the way in: a plant's callback taking them late); or a chaotic
start, the plant's ticks 5-30 ms late at 30 or 60 % of its samples for the first 0.2 s only (as
separate processes beside a busy one start). Per case, for
the filter as shipped, the filter with ``detune_age`` 0 (the paper's gains whatever the samples'
age) and the observer: the tip's largest excursion past the set-point (% of the 0.7 rad step),
samples at the +/-10 V limit, max |u|, and the chatter bands: the standard deviation of u's
sample-to-sample change and of sigma/b4.

**Real runs** (``--real N``): ``flexjoint run --free-running [--separate] --duration 6 --no-plots``
with ``velocity_source`` filter and observer, alternated, each beside one busy process
(``python3 -c "while True: pass"``) started before it and killed after. Per run, from its summary: the
tip past the set-point (% of the step), the time at the limit, max |u| commanded and asked, the
samples on time (the load it ran beside), and from the controller's last status its detune episodes
(``detune_age``), the samples' typical age and the round trip measured from the plant's reports of
the commands it applied, then.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from bench_nodes import Busy  # (benchmarks/ is on the path: these run as scripts)
from docblock import Tee, write_lines

from flexjoint_ros.nodes.build import controller_runtime, plant_runtime
from flexjoint_ros.parameters import ControllerConfig, PlantConfig, load_params_file
from flexjoint_ros.runtime.inject import Jitter, run_jittered

CONFIG = Path(__file__).resolve().parent.parent / "config" / "flexjoint.yaml"
STEPS = 6000
AMP = 0.35
SOURCES = ("filter", "observer")
CASES = (
    ("quiet (0.3 ms each way)", Jitter(0, 0.0)),
    ("2 ms each way", Jitter(0, 0.0, base=2e-3)),
    ("4 ms each way", Jitter(0, 0.0, base=4e-3)),
    ("1 % late 2-10 ms", Jitter(1, 0.01)),
    ("10 % late 2-10 ms, seed 0", Jitter(0, 0.1)),
    ("10 % late 2-10 ms, seed 1", Jitter(1, 0.1)),
    ("10 % late 2-10 ms, seed 2", Jitter(2, 0.1)),
    ("plant skips 10 %, seed 0", Jitter(0, 0.0, plant_fraction=0.1)),
    ("plant skips 10 %, seed 1", Jitter(1, 0.0, plant_fraction=0.1)),
    ("plant skips 30 %, seed 0", Jitter(0, 0.0, plant_fraction=0.3)),
    ("plant skips 30 %, seed 1", Jitter(1, 0.0, plant_fraction=0.3)),
    ("commands 3 ms later", Jitter(0, 0.0, command_extra=3e-3)),
    ("commands 5 ms later", Jitter(0, 0.0, command_extra=5e-3)),
    ("start: stalls 5-30 ms, seed 0", Jitter(0, 0.0, gaps_ms=(5, 30), plant_fraction=0.3, plant_until=0.2)),
    ("start: stalls 5-30 ms, seed 2", Jitter(2, 0.0, gaps_ms=(5, 30), plant_fraction=0.6, plant_until=0.2)),
    (
        "mid-run: 5-10 ms at 60 %, seed 0",
        Jitter(0, 0.0, gaps_ms=(5, 10), plant_fraction=0.6, plant_from=2.0, plant_until=2.5),
    ),
    (
        "mid-run: 5-10 ms at 60 %, seed 1",
        Jitter(1, 0.0, gaps_ms=(5, 10), plant_fraction=0.6, plant_from=2.0, plant_until=2.5),
    ),
)


#: the harness's columns: (velocity_source, detune_age or None for the shipped one)
COLUMNS = (("filter", None), ("filter", 0.0), ("observer", None))


def _harness(args: tuple[tuple[str, float | None], Jitter]) -> str:
    (source, detune), jitter = args
    loaded = load_params_file(CONFIG)
    plant = plant_runtime(replace(PlantConfig.from_params(loaded["plant"]), lockstep=False))
    cfg = ControllerConfig.from_params(loaded["controller"])
    cfg = replace(cfg, lockstep=False, command_period=10.0, velocity_source=source)
    c = controller_runtime(cfg if detune is None else replace(cfg, detune_age=detune))
    run = run_jittered(plant, c, STEPS, jitter)
    t = np.arange(1, STEPS) * 1e-3
    sp = np.where(t < 5.0, AMP, -AMP)
    past = np.nanmax(np.where(sp > 0, run.tip - sp, sp - run.tip)[500:]) / (2 * AMP) * 100
    rows = np.asarray(run.rows)
    at = int(np.nansum(np.abs(run.u) >= 10.0 - 1e-9))
    du, sb = np.std(np.diff(rows[:, 1])), np.std(rows[1000:, 3] / 10007.0)
    return f"{past:8.1f} {at:6d} {np.nanmax(np.abs(run.u)):6.2f} {du:7.3f} {sb:8.1f}"


def harness() -> None:
    print(f"harness: {STEPS / 1000:g} s free-running, the shipped set-point (edge at 5 s), runtime/inject.run_jittered")
    head = f"{'past %':>8} {'@lim':>6} {'max|u|':>6} {'du std':>7} {'sig/b4':>8}"
    titles = ("filter: ", "filter, detune_age 0: ", "observer: ")
    print(f"{'case':>32}" + "".join(f"   {t + head:>{len(head) + 22}}" for t in titles))
    jobs = [(col, j) for _, j in CASES for col in COLUMNS]
    with ProcessPoolExecutor(2) as ex:
        out = list(ex.map(_harness, jobs))
    k = len(COLUMNS)
    for n, (name, _) in enumerate(CASES):
        print(f"{name:>32}" + "".join(f"   {o:>{len(head) + 22}}" for o in out[k * n : k * n + k]))


def real(runs: int, busy: int = 1) -> None:
    beside = "one busy process" if busy == 1 else f"{busy} busy processes"
    print(f"\nreal runs beside {beside}: flexjoint run --free-running [--separate] --duration 6 ({runs} each)")
    print(
        f"{'mode':>10} {'source':>9} {'run':>4} {'past %':>7} {'@lim s':>7} {'max|u|':>7} {'asked':>7} {'on time %':>9}"
        f" {'RMS rad':>8} {'detuned':>7} {'age ms':>6} {'trip ms':>7}"
    )
    tally: dict[tuple[str, str], list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("composed", "separate"):
            for i in range(runs):
                for source in SOURCES:
                    pf = params_file(tmp, source)
                    out = Path(tmp) / f"{mode}_{source}_{i}"
                    cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--free-running", "--duration", "6"]
                    cmd += ["--no-plots", "--quiet", "--params-file", str(pf), "--out", str(out)]
                    cmd += ["--separate"] if mode == "separate" else []
                    with contextlib.ExitStack() as load:
                        for _ in range(busy):
                            load.enter_context(Busy(True))
                        subprocess.run(cmd, capture_output=True, timeout=180, check=False)
                    try:
                        s = json.loads((out / "summary.json").read_text())
                    except OSError:
                        print(f"{mode:>10} {source:>9} {i:4d}   no summary (the run failed)")
                        continue
                    on_time = s["real_time"].get("on_time_fraction")
                    past, rms = 100 * s["tip_past_set_point_fraction"], s["rms_tracking_error"]
                    tally.setdefault((mode, source), []).append((past, rms))
                    c = s.get("controller", {})  # its last status: detune episodes, the samples' typical age
                    print(
                        f"{mode:>10} {source:>9} {i:4d} {past:7.1f} "
                        f"{s['time_at_voltage_limit_s']:7.3f} {s['max_abs_voltage']:7.2f} {s['max_abs_demand']:7.2f} "
                        f"{100 * on_time if on_time is not None else float('nan'):9.1f} {rms:8.5f} "
                        f"{c.get('detune_episodes', '?'):>7} {c.get('typical_age_ms', float('nan')):6.2f}"
                        f" {c.get('round_trip_ms', float('nan')):7.2f}",
                        flush=True,
                    )
    for (mode, source), rows in tally.items():
        held = sorted(r for p, r in rows if p <= 20.0)
        rms = f"; RMS of those {held[0]:.4f}-{held[-1]:.4f} rad" if held else ""
        away = sum(p > 20.0 for p, _ in rows)
        print(f"  {mode} {source}: {away} of {len(rows)} ran away (more than 20 % past the set-point){rms}")


def params_file(tmp: str, source: str) -> Path:
    params = yaml.safe_load(CONFIG.read_text())
    params["/**/controller"]["ros__parameters"]["velocity_source"] = source
    pf = Path(tmp) / f"{source}.yaml"
    pf.write_text(yaml.safe_dump(params))
    return pf


def shipped_runs() -> None:
    """The shipped run (lockstep, composed, 10 s; --rtf 0) with each source: RMS and the bands from its bag."""
    from flexjoint_ros.app.report import load_run, summarize

    print("\nthe shipped run, lockstep (flexjoint run --rtf 0 --no-plots), each velocity source:")
    print(f"{'source':>9} {'RMS rad':>8} {'max|u|':>7} {'du std':>7} {'sig/b4 std':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for source in SOURCES:
            out = Path(tmp) / source
            cmd = [sys.executable, "-m", "flexjoint_ros.app.cli", "run", "--rtf", "0", "--no-plots", "--quiet"]
            cmd += ["--params-file", str(params_file(tmp, source)), "--out", str(out)]
            subprocess.run(cmd, capture_output=True, timeout=300, check=False)
            run = load_run(out / "bag")
            s, it = summarize(run), run.internals
            du, sb = np.std(np.diff(it[:, 1])), np.std(it[1000:, 3] / 10007.0)
            print(
                f"{source:>9} {s['rms_tracking_error']:8.5f} {s['max_abs_voltage']:7.2f} {du:7.3f} {sb:10.1f}",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", type=int, default=0, metavar="N", help="also N real runs of each kind (default 0)")
    ap.add_argument("--shipped", action="store_true", help="also the shipped lockstep run with each source")
    ap.add_argument("--no-harness", action="store_true", help="the real runs only")
    ap.add_argument("--busy", type=int, default=1, metavar="N", help="real runs beside N busy processes (default 1)")
    ap.add_argument("--write-docs", action="store_true", help="also write the output into docs/reference/faults.md")
    a = ap.parse_args()
    with Tee() as lines:
        if not a.no_harness:
            harness()
        if a.shipped:
            shipped_runs()
        if a.real:
            real(a.real, a.busy)
    if a.write_docs:
        write_lines("jitter" + ("-real" if a.no_harness else "") + (f"-busy{a.busy}" if a.busy != 1 else ""), lines)


if __name__ == "__main__":
    main()
