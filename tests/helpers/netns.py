"""Two "hosts" for a test: network namespaces joined by a veth pair (Linux, root).

Traffic between them stays on the pair; nothing is bound in the test machine's own namespace.
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import subprocess
from dataclasses import dataclass


@dataclass(frozen=True)
class Host:
    namespace: str
    address: str

    def command(self, *args: str) -> list[str]:
        """`args` run inside this host's namespace."""
        return ["ip", "netns", "exec", self.namespace, *args]


def available() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@contextlib.contextmanager
def two_hosts():
    """(station host, fleet host): 10.213.N.1 and 10.213.N.2 on a veth pair, loopback up in each."""
    tag = f"{random.randrange(16**6):06x}"
    subnet = random.randrange(1, 250)
    a, b = Host(f"utm-a-{tag}", f"10.213.{subnet}.1"), Host(f"utm-b-{tag}", f"10.213.{subnet}.2")
    made: list[str] = []
    try:
        for host in (a, b):
            _ip("netns", "add", host.namespace)
            made.append(host.namespace)
        _ip("link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        for host, end in ((a, f"va{tag}"), (b, f"vb{tag}")):
            _ip("link", "set", end, "netns", host.namespace)
            _ip("-n", host.namespace, "addr", "add", f"{host.address}/24", "dev", end)
            _ip("-n", host.namespace, "link", "set", end, "up")
            _ip("-n", host.namespace, "link", "set", "lo", "up")
        yield a, b
    finally:
        for namespace in made:  # deleting a namespace deletes its end of the pair, and so the pair
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True)
