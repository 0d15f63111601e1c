"""Hosts for a test: network namespaces on a bridge of their own (Linux, root).

Traffic between them stays inside the namespaces; nothing is bound in the test machine's own.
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
def hosts(count: int):
    """`count` hosts 10.213.N.1, .2, ... on one switch: a bridge in a namespace of its own, a veth pair from
    it to each host, loopback up everywhere."""
    tag = f"{random.randrange(16**5):05x}"
    subnet = random.randrange(1, 250)
    switch = f"utm-sw-{tag}"
    made: list[str] = []
    try:
        _ip("netns", "add", switch)
        made.append(switch)
        _ip("-n", switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", switch, "link", "set", "br0", "up")
        out = []
        for n in range(1, count + 1):
            host = Host(f"utm-h{n}-{tag}", f"10.213.{subnet}.{n}")
            _ip("netns", "add", host.namespace)
            made.append(host.namespace)
            _ip("link", "add", f"uh{n}{tag}", "netns", host.namespace, "type", "veth", "peer", "name", f"us{n}{tag}", "netns", switch)
            _ip("-n", switch, "link", "set", f"us{n}{tag}", "master", "br0", "up")
            _ip("-n", host.namespace, "addr", "add", f"{host.address}/24", "dev", f"uh{n}{tag}")
            _ip("-n", host.namespace, "link", "set", f"uh{n}{tag}", "up")
            _ip("-n", host.namespace, "link", "set", "lo", "up")
            out.append(host)
        yield out
    finally:
        for namespace in reversed(made):  # a namespace takes its ends of the pairs with it
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True)
