"""Two network namespaces of a test's own, joined by a veth pair (a /30, no default route).

Nothing leaves the namespaces; DDS discovery multicast is routed onto the veth only.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager

import pytest


def _sh(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(list(cmd), capture_output=True, text=True, timeout=30)


class Link:
    """Namespaces ``a`` and ``b`` joined by veth."""

    def __init__(self, tag: str) -> None:
        self.ns = (f"fj{tag}a", f"fj{tag}b")
        self.dev = (f"fj{tag}va", f"fj{tag}vb")
        octet = 1 + int(tag) % 250
        self.ip = (f"10.254.{octet}.1", f"10.254.{octet}.2")
        self.method = ""

    def up(self) -> None:
        a, b = self.ns
        va, vb = self.dev
        steps = [
            ("ip", "netns", "add", a),
            ("ip", "netns", "add", b),
            ("ip", "link", "add", va, "type", "veth", "peer", "name", vb),
            ("ip", "link", "set", va, "netns", a),
            ("ip", "link", "set", vb, "netns", b),
        ]
        for ns, dev, ip in ((a, va, self.ip[0]), (b, vb, self.ip[1])):
            steps += [
                ("ip", "-n", ns, "addr", "add", f"{ip}/30", "dev", dev),
                ("ip", "-n", ns, "link", "set", dev, "up"),
                ("ip", "-n", ns, "link", "set", "lo", "up"),
                # DDS discovery multicast, onto the veth only
                ("ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", dev),
            ]
        for cmd in steps:
            r = _sh(*cmd)
            if r.returncode != 0:
                self.down()
                pytest.skip(f"cannot build the test network ({' '.join(cmd)}): {r.stderr.strip()}")

    def down(self) -> None:
        for ns in self.ns:
            _sh("ip", "netns", "del", ns)  # takes its end of the veth with it


@contextmanager
def built(link: Link) -> Iterator[Link]:
    """``link`` up for the test and down after it; skips with the reason where it cannot be."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    if shutil.which("ip") is None:
        pytest.skip("iproute2 (ip) is not installed")
    link.up()
    try:
        yield link
    finally:
        link.down()
