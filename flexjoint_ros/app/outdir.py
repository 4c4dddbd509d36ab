"""One policy for every command that writes a directory.

An output directory that exists and holds anything is refused, unless
``--force``; then only what the command itself writes there (its own file
names, given as globs) is removed first, never anything else. A default
directory is always a fresh name: two runs started in the same second get
``run_..._HHMMSS`` and ``run_..._HHMMSS_2``.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

from flexjoint_ros.errors import OutputError

__all__ = ["check", "claim", "fresh"]


def check(out: Path, owned: Sequence[str], *, force: bool, command: str) -> None:
    """Refuse ``out`` before any work is done, unless it is empty or ``force``."""
    if out.exists() and not out.is_dir():
        msg = f"{out} is a file, not a directory; choose another --out"
        raise OutputError(msg)
    if out.exists() and any(out.iterdir()) and not force:
        msg = (
            f"{out} exists and is not empty; flexjoint {command} never overwrites a directory: choose another "
            f"--out, or pass --force to replace what {command} writes there ({', '.join(owned)})"
        )
        raise OutputError(msg)


def claim(out: Path, owned: Sequence[str], *, force: bool, command: str) -> Path:
    """Make ``out`` ready: checked as :func:`check`, with ``force`` cleared of ``owned`` only."""
    check(out, owned, force=force, command=command)
    if out.exists():
        for pattern in owned:
            for p in out.glob(pattern):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def fresh(parent: Path, prefix: str) -> Path:
    """A new directory ``parent/prefix_YYYYmmdd_HHMMSS[_N]``, created atomically (never shared)."""
    stem = f"{prefix}_{datetime.now():%Y%m%d_%H%M%S}"
    parent.mkdir(parents=True, exist_ok=True)
    for n in range(1, 10_000):
        path = parent / (stem if n == 1 else f"{stem}_{n}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    msg = f"no free directory name {stem}_N in {parent}"
    raise OutputError(msg)
