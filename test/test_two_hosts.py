"""Nodes on two hosts: map_server and renderer in one network namespace, the pose nodes and the car's drive in
another, joined by a veth pair, Fast DDS on UDP only (its shared memory would bypass the network: namespaces
share /dev/shm) with 4 MB socket buffers (an image is 100s of KB in 64 KB datagrams; with the kernel's default
200 KB receive buffer 6 of 31 frames got through). Every frame must get its refined pose; the latency against
the same graph in one namespace is measured by `pytest -m bench test/test_two_hosts.py -s`. Needs root, as CI has;
skipped otherwise."""

import json
import os
import random
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from dels3d_ros.launch.processes import node_executable, ros_env, stop

pytestmark = pytest.mark.graph

HERE = Path(__file__).resolve().parent
UDP_ONLY = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor><transport_id>udp</transport_id><type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize><receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only" is_default_profile="true">
    <rtps><userTransports><transport_id>udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports></rtps>
  </participant>
</profiles>
"""
RATE = 5.0     # frames/s


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    """Two network namespaces joined by a veth pair (10.231.0.1 <-> .2, multicast routed over it)."""
    if os.geteuid() != 0 or not shutil.which("ip"):
        pytest.skip("needs root and iproute2 (ip) to make network namespaces")
    tag = f"d3{os.getpid() % 100000}"
    hosts = (f"{tag}a", f"{tag}b")
    try:
        for ns in hosts:
            ip("netns", "add", ns)
    except subprocess.CalledProcessError as e:
        pytest.skip(f"cannot make network namespaces here: {e.stderr.strip()}")
    rmem = Path("/proc/sys/net/core/rmem_max")
    rmem_was = int(rmem.read_text())
    if rmem_was < 4194304:        # the profile's buffers are capped by it (global, not per namespace)
        rmem.write_text("4194304")
    try:
        ip("link", "add", f"{tag}va", "type", "veth", "peer", "name", f"{tag}vb")
        for k, (ns, dev) in enumerate(zip(hosts, (f"{tag}va", f"{tag}vb"), strict=True)):
            ip("link", "set", dev, "netns", ns)
            ip("-n", ns, "addr", "add", f"10.231.0.{k + 1}/24", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)      # SPDP discovery is multicast
        yield hosts, f"{tag}vb"
    finally:
        for ns in hosts:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        if rmem_was < 4194304:
            rmem.write_text(str(rmem_was))


def in_ns(ns: str, cmd: list[str], env: dict) -> tuple[subprocess.Popen, list[str]]:
    """The command in the namespace, its output drained on a thread (a full pipe would block the node)."""
    p = subprocess.Popen(["ip", "netns", "exec", ns, *cmd], env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(p.stdout), daemon=True).start()
    return p, lines


def node(name: str, **params) -> list[str]:
    cmd = [str(node_executable(name)), "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    return cmd


def play(placement: dict[str, str], client_ns: str, tiny_dataset, drive_bag, env: dict) -> dict:
    """The four nodes placed in namespaces, the drive client in client_ns; its JSON."""
    nodes = {"map_server": node("map_server", map_path=tiny_dataset / "map"),
             "renderer": node("renderer", tile_radius=60.0, refetch_distance=10.0),
             "pose_cnn": node("pose_cnn"), "pose_gru": node("pose_gru")}
    env = {**env, "ROS_DOMAIN_ID": str(random.randint(1, 100))}   # above 101 its ports fall in the ephemeral range
    procs = {n: in_ns(placement[n], cmd, env) for n, cmd in nodes.items()}
    try:
        run = subprocess.run(["ip", "netns", "exec", client_ns, sys.executable, str(HERE / "drive_client.py"),
                              str(drive_bag), str(RATE)], env=env, capture_output=True, text=True, timeout=180)
    finally:
        for p, _ in procs.values():
            stop(p)
    logs = {n: "".join(lines)[-1500:] for n, (_, lines) in procs.items()}
    assert run.returncode == 0 and run.stdout.strip(), (run.stdout, run.stderr[-3000:], logs)
    return json.loads(run.stdout.strip().splitlines()[-1])


def veth_bytes(ns: str, dev: str) -> int:
    stats = [f"/sys/class/net/{dev}/statistics/{k}_bytes" for k in ("rx", "tx")]
    out = subprocess.run(["ip", "netns", "exec", ns, "cat", *stats], capture_output=True, text=True, check=True)
    return sum(int(v) for v in out.stdout.split())


@pytest.fixture
def udp_env(tmp_path):
    profile = tmp_path / "udp_only.xml"
    profile.write_text(UDP_ONLY)
    env = {**ros_env(), "FASTDDS_DEFAULT_PROFILES_FILE": str(profile), "PYTHONPATH": str(HERE.parent)}
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
    return env


SPLIT = {"map_server": 0, "renderer": 0, "pose_cnn": 1, "pose_gru": 1}    # host of each node; the car on 1


def test_map_side_and_pose_side_on_two_hosts_over_udp_give_every_frame_a_refined_pose(two_hosts, tiny_dataset,
                                                                                      drive_bag, udp_env):
    hosts, veth = two_hosts
    before = veth_bytes(hosts[1], veth)
    split = play({n: hosts[h] for n, h in SPLIT.items()}, hosts[1], tiny_dataset, drive_bag, udp_env)
    crossed = veth_bytes(hosts[1], veth) - before
    print(json.dumps({"two_hosts": split, "veth_bytes": crossed}))
    assert split["refined"] == split["frames"] > 20, split
    # the label maps (152 x 128 ids each) and the poses went over the veth, not through shared memory
    assert crossed > split["frames"] * 152 * 128, crossed


@pytest.mark.bench
def test_latency_added_by_the_second_host(two_hosts, tiny_dataset, drive_bag, udp_env):
    """The README's figure: the same drive through the split graph and through the graph on one host."""
    hosts, _ = two_hosts
    split = play({n: hosts[h] for n, h in SPLIT.items()}, hosts[1], tiny_dataset, drive_bag, udp_env)
    one = play(dict.fromkeys(SPLIT, hosts[0]), hosts[0], tiny_dataset, drive_bag, udp_env)
    print(json.dumps({"two_hosts": split, "one_host": one,
                      "added_latency_median_ms": round(split["median_ms"] - one["median_ms"], 1)}))
    assert split["refined"] == one["refined"] == split["frames"], (split, one)
