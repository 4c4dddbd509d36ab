"""Faults on the loop runtimes, shipped configuration: prints figures, asserts nothing.

    python benchmarks/bench_faults.py [--write-docs]

With ``--write-docs`` the figures also go into docs/reference/faults.md (its "harness" block).

The plant and the controller built as the nodes build them (nodes/build.py) from
config/flexjoint.yaml, free-running (where a stall is a stall), on one injected
wall clock (runtime/inject.py): deterministic, so each figure is the same on
every machine. The set-point is the shipped 0.35 rad square wave with its
period stretched to 10 s, so that a fault 20-500 ms after the edge at 5 s is
mid-move and the next edge is 5 s away.

* Stalls mid-move (the controller stopped 0.2 s, the plant 0.3 s): the tip's
  overshoot past the set-point, in % of the 0.7 rad step, and its distance to
  the set-point 2.5 s after the resume, with the recovery (the default) and
  with the plain re-initialisation at the joint's state it replaced.
* The same stalls told of the plant's hold (as a real run is): the drift at the resume, the
  largest excursion after it, the distance to the set-point 1-1.5 s after, the largest command in
  the first second and how long the ramp took to reach the limit, if it did.
* A hold of the amplifier (a second sender: the plant holds 0 V while the
  controller goes on), 0.3-0.5 s: the largest disturbance estimate and command
  in the 2 s after the release, with the plant's status reaching the
  controller 5 ms after each edge (the default) and without it.
* Starvation (the controller stopped 20-45 ms of every 50-85 ms from 1 s on, taking its
  queue at once each time): the tip's largest distance to the same run unstarved, the
  largest command and the longest run of samples at the limit (issue 19's target: within
  3x the quiet tracking error, nothing at the limit for longer than 5 ms).
"""

from __future__ import annotations

import argparse
import contextlib
import io
from dataclasses import replace
from pathlib import Path

import numpy as np
from docblock import FAULTS_PAGE, write_block  # (benchmarks/ is on the path: these run as scripts)

from flexjoint_ros.nodes.build import controller_runtime, plant_runtime
from flexjoint_ros.parameters import ControllerConfig, PlantConfig, load_params_file
from flexjoint_ros.runtime.inject import run_with_fault

CONFIG = Path(__file__).resolve().parent.parent / "config" / "flexjoint.yaml"
STEPS = 10_000


def shipped(*, recover: bool = True):
    loaded = load_params_file(CONFIG)
    plant = replace(PlantConfig.from_params(loaded["plant"]), lockstep=False)
    ctrl = replace(ControllerConfig.from_params(loaded["controller"]), lockstep=False, command_period=10.0)
    c = controller_runtime(ctrl)
    c.recover_after_gaps = recover
    return plant_runtime(plant), c, ctrl.command_amplitude


def stalls() -> None:
    print("stall mid-move (edge +0.35 -> -0.35 rad at 5 s)   overshoot % of step   |tip - set-point| 2.5 s after, %")
    print(f"{'fault':>26} {'starts':>7}   {'recovery':>9} {'re-init':>9}   {'recovery':>9} {'re-init':>9}")
    for fault, n in (("controller", 200), ("plant", 300)):
        for first in (5020, 5100, 5200, 5500):
            row = []
            for recover in (True, False):
                plant, c, amp = shipped(recover=recover)
                tip = run_with_fault(plant, c, STEPS, fault=fault, first=first, samples=n).tip
                resume, step = first + n, 2 * amp
                row.append(
                    (100 * max(0.0, -amp - np.min(tip[resume:9990])) / step, 100 * abs(tip[resume + 2500] + amp) / step)
                )
            label = f"{fault} stopped {n / 1000:.1f} s"
            overshoot, late = f"{row[0][0]:9.1f} {row[1][0]:9.1f}", f"{row[0][1]:9.1f} {row[1][1]:9.1f}"
            print(f"{label:>26} {first / 1000:6.2f}s   {overshoot}   {late}")


def resumes() -> None:
    """Stalls mid-move as a real run has them: the plant's watchdog hold and its release told to the
    controller (its status on /diagnostics), so that the resume is a release: the ramp from 0 V."""
    print("\nresume told of the plant's hold (edge at 5 s; past: % of the 0.7 rad step)")
    head = f"{'past at resume':>15} {'most after':>10} {'|e| 1-1.5 s':>11} {'max|u| 1st s':>12} {'to 10 V':>10}"
    print(f"{'stall':>26} {'starts':>7} {head}")
    for fault, n in (("controller", 200), ("controller", 1000), ("plant", 300)):
        for first in (5020, 5200, 5500):
            plant, c, amp = shipped()
            run = run_with_fault(plant, c, STEPS, fault=fault, first=first, samples=n, told=True)
            tip, r, step = run.tip, first + n, 2 * amp
            at = 100 * max(0.0, -amp - tip[r]) / step
            most = 100 * max(0.0, -amp - np.min(tip[r:9990])) / step
            late = 100 * np.max(np.abs(tip[r + 1000 : r + 1500] + amp)) / step
            u = np.nan_to_num(run.u[r : r + 1000])
            k = int(np.nonzero(u)[0][0])
            ramp = int(np.argmax(np.abs(u[k:]) > 9.999)) if np.any(np.abs(u[k:]) > 9.999) else 0
            label = f"{fault} stopped {n / 1000:.1f} s"
            print(
                f"{label:>26} {first / 1000:6.2f}s {at:14.1f}% {most:9.1f}% {late:10.2f}% {np.max(np.abs(u)):10.2f} V"
                f" {ramp:>7} ms"
            )


def holds() -> None:
    plant, c, _ = shipped()
    quiet = run_with_fault(plant, c, 9000)
    steady_e, steady_u = np.nanmax(np.abs(quiet.e_hat[1000:])), np.nanmax(np.abs(quiet.u[1000:]))
    print(f"\nplant holds 0 V (second sender); no fault: max |e_hat| {steady_e:.2f} V, max |u| {steady_u:.2f} V")
    told, blind = f"{'told: max|e_hat|':>16} {'max|u|':>7} {'at limit':>9}", f"{'blind: max|e_hat|':>17} {'max|u|':>7}"
    print(f"{'hold':>14}   {told}   {blind}")
    for first, n in ((3000, 500), (5100, 500), (7000, 300)):
        out = []
        for told in (True, False):
            plant, c, _ = shipped()
            run = run_with_fault(plant, c, 9000, fault="hold", first=first, samples=n, told=told)
            after = slice(first + n, first + n + 2000)
            u = run.u[after]
            out.append((np.nanmax(np.abs(run.e_hat[after])), np.nanmax(np.abs(u)), int(np.sum(np.abs(u) >= 9.999))))
        label = f"{first / 1000:.1f}+{n / 1000:.1f} s"
        told, blind = (
            f"{out[0][0]:14.2f} V {out[0][1]:5.2f} V {out[0][2]:6d} ms",
            f"{out[1][0]:15.2f} V {out[1][1]:5.2f} V",
        )
        print(f"{label:>14}   {told}   {blind}")


def starvation() -> None:
    """The controller stopped ``stop`` of every ``period`` ms (a machine too busy for it), with the
    starved gains (2 x tau, 2 x k while backlogs come) and without them (the loop before them)."""
    plant, c, _ = shipped()
    quiet = run_with_fault(plant, c, STEPS)
    y_m = quiet.model_tip  # the reference model's tip angle, the same in every run
    quiet_e = np.nanmax(np.abs(quiet.tip - y_m)[1000:])
    print(f"\nstarved controller: max |true tip - reference| against the quiet run's {quiet_e:.4f} rad")
    print("(stopped / period)       starved gains: max |e|   at the limit    without them: max |e|   at the limit")
    for stop, period in ((45, 85), (30, 60), (20, 50), (10, 20)):
        cells = []
        for factor in (2.0, 1.0):
            plant, c, _ = shipped()
            c.starved_k_factor = c.starved_tau_factor = factor
            run = run_with_fault(plant, c, STEPS, fault="starve", first=1000, samples=stop, period=period)
            e = np.nanmax(np.abs(run.tip - y_m)[1000:])
            at, longest = int((np.abs(run.u[1000:]) >= 9.999).sum()), run.longest_at_limit(9.999, 1000)
            cells.append(f"{e:7.3f} rad = {e / quiet_e:4.2f} x   {at:3d} samples, {longest} ms")
        print(f"{stop:>8} / {period} ms        {cells[0]}        {cells[1]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write-docs", action="store_true", help=f"also write the figures into {FAULTS_PAGE.name}")
    args = ap.parse_args()
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        stalls()
        resumes()
        holds()
        starvation()
    print(printed.getvalue(), end="")
    if args.write_docs:
        body = (
            "The deterministic harness (the runtimes on one injected wall clock, the shipped configuration): "
            "the same figures on every machine, whatever its load.\n\n```\n" + printed.getvalue().strip("\n") + "\n```"
        )
        write_block(FAULTS_PAGE, "harness", "python benchmarks/bench_faults.py --write-docs", body)


if __name__ == "__main__":
    main()
