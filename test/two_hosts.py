"""Two "hosts" on one machine: two network namespaces joined by a veth pair, nothing else.

The robot's namespace and the perception box's each have only their loopback and their end of the
link, private addresses on that link only (``10.213.K.1/30`` and ``.2/30``) and a multicast route over
it, so DDS discovery (multicast, ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET) and data both cross the link and
no packet can reach any other network. Needs root (``ip netns``). The perception side also gets a
/dev/shm of its own, so that Fast DDS cannot take its shared-memory shortcut between the two.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Host:
    netns: str
    veth: str
    address: str
    private_shm: bool = False

    def command(self, argv: list[str]) -> list[str]:
        """``argv`` run inside this host's namespace (and its own /dev/shm if it has one)."""
        inner = argv
        if self.private_shm:
            inner = ["unshare", "--mount", "--propagation", "private", "sh", "-c",
                     'mount -t tmpfs -o size=512m osiris_shm /dev/shm && exec "$@"', "sh", *argv]
        return ["ip", "netns", "exec", self.netns, *inner]

    def bytes_received(self) -> int:
        out = subprocess.run(["ip", "netns", "exec", self.netns, "cat",
                              f"/sys/class/net/{self.veth}/statistics/rx_bytes"],
                             check=True, capture_output=True, text=True).stdout
        return int(out)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@contextmanager
def two_hosts(tag: str | None = None) -> Iterator[tuple[Host, Host]]:
    """(robot, perception box), torn down (namespaces, link) on exit."""
    k = os.getpid() % 250 + 1
    tag = tag or str(os.getpid())
    robot = Host(f"osr{tag}", f"osr{tag}"[:12] + "v", f"10.213.{k}.1")
    box = Host(f"osp{tag}", f"osp{tag}"[:12] + "v", f"10.213.{k}.2", private_shm=True)
    made: list[str] = []
    try:
        for host in (robot, box):
            _ip("netns", "add", host.netns)
            made.append(host.netns)
        _ip("link", "add", robot.veth, "netns", robot.netns, "type", "veth", "peer", "name", box.veth,
            "netns", box.netns)
        for host in (robot, box):
            ns = ["-n", host.netns]
            subprocess.run(["ip", "netns", "exec", host.netns, "sysctl", "-q", "-w",
                            f"net.ipv6.conf.{host.veth}.disable_ipv6=1"], capture_output=True)  # IPv4 only
            _ip(*ns, "link", "set", "lo", "up")
            _ip(*ns, "addr", "add", f"{host.address}/30", "dev", host.veth)
            _ip(*ns, "link", "set", host.veth, "up")
            _ip(*ns, "route", "add", "224.0.0.0/4", "dev", host.veth)  # discovery multicast on the link
        yield robot, box
    finally:
        for netns in made:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", netns], capture_output=True)


def dds_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a node on one of the hosts: the multi-host Fast DDS profile, discovery on
    the subnet (the link), the test's private domain."""
    env = dict(os.environ if base is None else base)
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(ROOT / "config" / "fastdds_robot.xml")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    env.pop("ROS_STATIC_PEERS", None)
    return env
