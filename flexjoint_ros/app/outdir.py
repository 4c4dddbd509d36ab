"""One policy for every command that writes a directory.

An output directory that exists and holds anything is refused, unless
``--force``; then only what the command itself writes there (its own file
names, given as globs) is removed first, never anything else. A default
directory is always a fresh name: two runs started in the same second get
``run_..._HHMMSS`` and ``run_..._HHMMSS_2``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

from flexjoint_ros.errors import OutputError

__all__ = ["check", "claim", "fresh"]


def _unusable(out: Path, exc: OSError, command: str) -> OutputError:
    """One line for every way a directory cannot be made or read (no traceback)."""
    parent = next((p for p in out.parents if p.exists()), None)
    if isinstance(exc, (NotADirectoryError, FileExistsError)) and parent is not None and not parent.is_dir():
        why = f"{parent} is a file, not a directory"
    elif isinstance(exc, PermissionError):
        why = f"no permission ({exc.filename or out})"
    else:
        why = exc.strerror or str(exc)
    return OutputError(f"cannot use --out {out}: {why}; choose another --out")


def check(out: Path, owned: Sequence[str], *, force: bool, command: str) -> None:
    """Refuse ``out`` before any work is done, unless it is empty or ``force``; and an ``out``
    that cannot be made (a file in the way, a missing or read-only parent)."""
    try:
        _check(out, owned, force=force, command=command)
    except OSError as exc:
        raise _unusable(out, exc, command) from None
    parent = next((p for p in out.parents if p.exists()), Path("."))
    if not out.exists() and (not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK)):
        why = f"{parent} is a file, not a directory" if not parent.is_dir() else f"no permission to write in {parent}"
        msg = f"cannot use --out {out}: {why}; choose another --out"
        raise OutputError(msg)


def _check(out: Path, owned: Sequence[str], *, force: bool, command: str) -> None:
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
    try:
        if out.exists():
            for pattern in owned:
                for p in out.glob(pattern):
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _unusable(out, exc, command) from None
    return out


def fresh(parent: Path, prefix: str) -> Path:
    """A new directory ``parent/prefix_YYYYmmdd_HHMMSS[_N]``, created atomically (never shared)."""
    stem = f"{prefix}_{datetime.now():%Y%m%d_%H%M%S}"
    try:
        parent.mkdir(parents=True, exist_ok=True)
        for n in range(1, 10_000):
            path = parent / (stem if n == 1 else f"{stem}_{n}")
            try:
                path.mkdir()
            except FileExistsError:
                continue
            return path
    except OSError as exc:
        raise _unusable(parent, exc, prefix) from None
    msg = f"no free directory name {stem}_N in {parent}"
    raise OutputError(msg)
