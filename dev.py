#!/usr/bin/env python3
"""Set up a virtual environment and run the package's main job or its tests.

    python3 dev.py run [flexjoint run options]   # the main job
    python3 dev.py test [pytest options]          # the test suite

Needs only python3 (3.10 or newer): the first call creates ``.venv`` beside
this file and installs the package with its ROS 2 Jazzy wheels from PyPI;
later calls reuse it (and reinstall when setup.py changes).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

HERE = Path(__file__).resolve().parent
VENV = Path(os.environ.get("FLEXJOINT_VENV", HERE / ".venv"))
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
STAMP = VENV / ".flexjoint-setup"


def _setup() -> None:
    digest = hashlib.sha256((HERE / "setup.py").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text() == digest and PY.exists():
        return
    if not PY.exists():
        print(f"dev.py: creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    print("dev.py: installing flexjoint_ros and its dependencies (ROS 2 Jazzy wheels from PyPI)", flush=True)
    subprocess.run(
        [str(PY), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-e", f"{HERE}[test]"],
        check=True,
    )
    STAMP.write_text(digest)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("run", "test"):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    _setup()
    what, rest = argv[0], argv[1:]
    if what == "run":
        cmd = [str(BIN / "flexjoint"), "run", *rest]
    else:
        # on every core, at most four (pytest-xdist; the ROS domains are split in four bands,
        # test/conftest.py); a test that asserts wall-clock timing takes the machine alone.
        # Work stealing: an idle worker takes queued tests from a busy one, so that the suite's
        # 10-20 s tests do not end it on one core (5 min 1 s against 5 min 23 s, one run each).
        # Options given replace these: `dev.py test -m "not ros and not slow"`.
        default = ["-q", "-n", "auto", "--maxprocesses", "4", "--dist", "worksteal"]
        cmd = [str(PY), "-m", "pytest", *(rest or default)]
    return subprocess.call(cmd, cwd=HERE)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
