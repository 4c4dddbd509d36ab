#!/usr/bin/env python3
"""The hand-made mutants of the test audit, replayed: each must fail the tests written for it.

    python tools/mutants_audit.py          # every mutant: its tests on the clean copy, then mutated
    python tools/mutants_audit.py --list

Each mutant is a small realistic bug (one edit in one file) that the suite once let through. The
script copies the tracked files to a scratch folder, checks that the named tests pass there
unchanged, then applies one mutant at a time and runs them again: a mutant is caught when they
fail. The scratch copy comes first on ``PYTHONPATH``, so the tests import it, not the clone.
mutmut's own mutants are tools/mutation.py's.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from mutation import copy_tracked  # tools/mutation.py, beside this script

HERE = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    what: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTANTS = (
    Mutant(
        "a second plant's stamps counted at 6, not 3",
        "flexjoint_ros/runtime/senders.py", "    stamp_events: int = 3\n", "    stamp_events: int = 6\n",
        ("test/test_runtime.py", "-k", "second_plant_at_10_hz"),
    ),
    Mutant(
        "the generic range check without its upper bound",
        "flexjoint_ros/parameters/configs.py", "if not (lo <= value <= hi):", "if not (lo <= value):",
        ("test/test_params.py", "-k", "every_ranged"),
    ),
    Mutant(
        "the settling band at 5 % instead of 2 %",
        "flexjoint_ros/app/compare.py", "SETTLING_BAND = 0.02", "SETTLING_BAND = 0.05",
        ("test/test_compare.py", "-k", "each_row_is_its_scenario"),
    ),
    Mutant(
        "a sample exactly at the voltage limit not counted",
        "flexjoint_ros/app/report.py", "np.abs(applied) >= limit * (1 - 1e-9)", "np.abs(applied) > limit",
        ("test/test_outputs.py", "-k", "counts_the_samples_applied"),
    ),
    Mutant(
        "the catch-up holds the last position instead of interpolating",
        "flexjoint_ros/runtime/controller.py", "between = pos0 + f * (pos1 - pos0)", "between = pos0",
        ("test/test_runtime.py", "-k", "caught_up_on_positions"),
    ),
    Mutant(
        "velocities from the message taken in reverse order",
        "flexjoint_ros/core/filters.py",
        "else np.asarray(velocity, dtype=np.float64)", "else np.asarray(velocity, dtype=np.float64)[::-1]",
        ("test/test_runtime.py", "-k", "velocities_from_the_message"),
    ),
    Mutant(
        "every block of runs drawn from the same spawn key",
        "flexjoint_ros/core/montecarlo.py",
        "np.random.SeedSequence(seed, spawn_key=(block,))", "np.random.SeedSequence(seed, spawn_key=(0,))",
        ("test/test_montecarlo.py", "-k", "depend_on_the_seed"),
    ),
    Mutant(
        "the disturbance's frequency used as rad/s instead of Hz",
        "flexjoint_ros/core/plant.py", "return 2.0 * math.pi * self.frequency_hz", "return self.frequency_hz",
        ("test/test_plant.py", "-k", "disturbance"),
    ),
    Mutant(
        # the lockstep-equals-offline tests share the law, and the paper's exact solution checks the
        # continuous loop (core/continuous.py), not this one: the tests below hold it to a relation
        # derived by hand (sigma_dot = b'b (d + u_n) - k sigma) and to the gains' own arithmetic
        "the UDE's sign flipped",
        "flexjoint_ros/core/controller.py", "u_n = -(sigma + k * integral)", "u_n = (sigma + k * integral)",
        ("test/test_antiwindup.py", "test/test_controller.py",
         "-k", "keeps_sigma_and_the_estimate or plain_gain_change"),
    ),
)  # fmt: skip


def _pytest(work: Path, tests: tuple[str, ...]) -> int:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(work), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:xdist", "-p", "no:cacheprovider", *tests]
    return subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True).returncode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="list the mutants and their tests")
    args = ap.parse_args(argv)
    if args.list:
        for m in MUTANTS:
            print(f"{m.path}: {m.what}\n  - {m.old.strip()}\n  + {m.new.strip()}\n  tests: {' '.join(m.tests)}")
        return 0
    work = Path(tempfile.mkdtemp(prefix="flexjoint-audit-"))
    try:
        copy_tracked(work)
        missed = 0
        for m in MUTANTS:
            path = work / m.path
            clean = path.read_text()
            if clean.count(m.old) != 1:
                print(f"{m.path}: the text to mutate is not there once ({clean.count(m.old)} times): {m.old!r}")
                missed += 1
                continue
            if _pytest(work, m.tests) != 0:
                print(f"NOT A CHECK   {m.what}: its tests fail without the mutant ({' '.join(m.tests)})")
                missed += 1
                continue
            path.write_text(clean.replace(m.old, m.new))
            try:
                caught = _pytest(work, m.tests) != 0
            finally:
                path.write_text(clean)
            missed += not caught
            print(f"{'caught  ' if caught else 'SURVIVED'}      {m.what} ({m.path}; {' '.join(m.tests)})")
        print(f"{len(MUTANTS) - missed} of {len(MUTANTS)} mutants caught")
        return 1 if missed else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
