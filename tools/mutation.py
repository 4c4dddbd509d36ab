#!/usr/bin/env python3
"""Mutation testing of the package with mutmut: the score, and the mutants the tests let through.

    python tools/mutation.py                                   # core/, runtime/, parameters/, io/cdr.py
    python tools/mutation.py flexjoint_ros/runtime/senders.py  # the module you changed
    python tools/mutation.py flexjoint_ros/core/plant.py --tests test/test_plant.py test/test_properties.py
    python tools/mutation.py flexjoint_ros/runtime/controller.py --tests test/test_runtime.py \
        --names 'flexjoint_ros.runtime.controller.xǁControllerRuntimeǁ_catch_up*'   # one function

mutmut (``pip install -e '.[mutation]'``) makes small changes to the source, one at a time, and runs
the tests that reach each changed function; a mutant no test fails on "survived". This runs it in a
scratch copy of the tracked files (``--work``, default a temporary folder), so the clone is never
touched, on the tests that need neither DDS nor root nor the machine to themselves (``-m`` below),
then prints the score per module and every survivor with its diff.

It takes minutes per module on a 2-core machine (mutmut first runs the selected tests once under a
tracer to learn which test reaches which function). It is a developer's tool, not part of the suite.
mutmut mutates code inside functions only: a default in a dataclass field is not mutated.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
DEFAULT = ["flexjoint_ros/core/*", "flexjoint_ros/runtime/*", "flexjoint_ros/parameters/*", "flexjoint_ros/io/cdr.py"]
MARKERS = "not ros and not dask and not root and not wallclock"


def _mutmut() -> str:
    exe = shutil.which("mutmut", path=os.path.dirname(sys.executable)) or shutil.which("mutmut")
    if exe is None:
        sys.exit("tools/mutation.py: mutmut is not installed here: pip install -e '.[mutation]'")
    return exe


def copy_tracked(work: Path) -> None:
    """The repository's tracked files, as they are in the working tree, into ``work`` (a scratch copy
    to mutate; tools/mutants_audit.py uses it too)."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=HERE, capture_output=True, check=True).stdout
    for name in files.decode().split("\0"):
        if name:
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(HERE / name, work / name)


def _config(work: Path, modules: list[str], tests: list[str]) -> None:
    def toml_list(items: list[str]) -> str:
        return "[" + ", ".join(json.dumps(i) for i in items) + "]"

    with open(work / "pyproject.toml", "a") as f:
        f.write(
            "\n[tool.mutmut]\n"
            'source_paths = ["flexjoint_ros/"]\n'
            f"only_mutate = {toml_list(modules)}\n"
            # what the tests read beside the package (config/, README.md, launch/, ...)
            f"also_copy = {toml_list(sorted(_top_level(work) - {'flexjoint_ros/', 'test/'}))}\n"
            f"pytest_add_cli_args_test_selection = {toml_list([*tests, '-m', MARKERS])}\n"
            # one process per mutant: no xdist workers inside it
            'pytest_add_cli_args = ["-p", "no:xdist", "-q"]\n'
        )


def _top_level(work: Path) -> set[str]:
    return {p.name + ("/" if p.is_dir() else "") for p in work.iterdir() if p.name != "mutants"}


def _module(mutant: str) -> str:
    """``flexjoint_ros.runtime.senders.xǁSenderWatchǁupdate__mutmut_3`` -> ``flexjoint_ros.runtime.senders``."""
    head = mutant.split("__mutmut_")[0]
    parts = head.split(".")
    return ".".join(parts[:-1]) if parts else head


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help="files or globs under flexjoint_ros/ (default: the four packages)")
    ap.add_argument("--tests", nargs="+", default=["test/"], help="the tests run against each mutant (default test/)")
    ap.add_argument(
        "--names",
        nargs="+",
        default=[],
        help="only the mutants of these functions (mutmut's names; * globs), e.g. "
        "'flexjoint_ros.runtime.controller.xǁControllerRuntimeǁ_catch_up*'",
    )
    ap.add_argument("--work", type=Path, help="the scratch folder (kept; default a temporary one, removed)")
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    modules = args.modules or DEFAULT
    for m in modules:
        if not m.startswith("flexjoint_ros/") or not (m.endswith(".py") or m.endswith("*")):
            ap.error(f"{m!r}: give a file or a glob under flexjoint_ros/ ending in .py or *")
        if not any(HERE.glob(m)):
            ap.error(f"{m!r}: no such file")
    exe = _mutmut()
    work = args.work or Path(tempfile.mkdtemp(prefix="flexjoint-mutation-"))
    try:
        work.mkdir(parents=True, exist_ok=True)
        copy_tracked(work)
        _config(work, modules, args.tests)
        run = subprocess.run([exe, "run", "--max-children", str(args.max_children), *args.names], cwd=work)
        if run.returncode != 0:
            print(f"tools/mutation.py: mutmut run exited {run.returncode}", file=sys.stderr)
            return run.returncode
        res = subprocess.run([exe, "results", "--all", "true"], cwd=work, capture_output=True, text=True, check=True)
        status = {}
        for line in res.stdout.splitlines():
            name, _, state = line.strip().rpartition(": ")
            if name:
                status[name] = state
        per: dict[str, Counter[str]] = {}
        for name, state in status.items():
            if state != "not checked":  # outside --names: not run, not scored
                per.setdefault(_module(name), Counter())[state] += 1
        print(f"\n{'module':48} {'mutants':>7} {'killed':>7} {'survived':>8} {'score':>6}")
        total = Counter[str]()
        for mod, c in sorted(per.items()):
            total += c
            n = sum(c.values())
            print(f"{mod:48} {n:7d} {c['killed']:7d} {c['survived']:8d} {c['killed'] / n:6.1%}")
        n = sum(total.values())
        if n:
            print(f"{'all':48} {n:7d} {total['killed']:7d} {total['survived']:8d} {total['killed'] / n:6.1%}")
        others = {s for s in total if s not in ("killed", "survived")}
        if others:
            print("other outcomes: " + ", ".join(f"{s} {total[s]}" for s in sorted(others)))
        survivors = [name for name, state in status.items() if state == "survived"]
        for name in survivors:
            shown = subprocess.run([exe, "show", name], cwd=work, capture_output=True, text=True)
            lines = shown.stdout.splitlines()
            diff = [ln for ln in lines if ln.startswith(("-", "+")) and not ln.startswith(("---", "+++"))]
            print(f"\nsurvived: {name}\n  " + "\n  ".join(diff))
        return 0
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
