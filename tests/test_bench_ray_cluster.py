"""A tiny benchmark on a two-node Ray cluster started on this machine gives the process pool's numbers.

Each node is a ``ray start --block`` process (head, then a worker joining it, one CPU each); ending
that process ends its node. Skipped, with the reason, where Ray cannot start nodes here.
"""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from l2s_mj.benchmark import run_benchmark
from l2s_mj.benchmark.config import parse_config

TINY = {"name": "tiny_cluster", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 2,
        "episode": {"steps": 3, "camera": {"width": 80, "height": 60}}, "rerun": False}
RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _start_node(args, log):
    environ = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    return subprocess.Popen([RAY, "start", "--block", "--num-cpus", "1", "--disable-usage-stats", *args],
                            stdout=log, stderr=subprocess.STDOUT, env=environ, start_new_session=True)


def _stop(process) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def _nodes_alive(address: str) -> int:
    script = ("import ray; ray.init(address=%r, log_to_driver=False); "
              "print(sum(n['Alive'] for n in ray.nodes())); ray.shutdown()" % address)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    return int(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 and out.stdout.strip() else 0


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ray")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    log = open(folder / "nodes.log", "w")
    head = _start_node(["--head", "--port", str(port), "--node-ip-address", "127.0.0.1", "--include-dashboard",
                        "false", "--temp-dir", str(folder / "session")], log)
    nodes = [head]
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and head.poll() is None and _nodes_alive(address) < 1:
            time.sleep(2)
        if head.poll() is not None or _nodes_alive(address) < 1:
            pytest.skip(f"Ray could not start a head node here (see {folder / 'nodes.log'})")
        nodes.append(_start_node(["--address", address, "--node-ip-address", "127.0.0.1"], log))
        while time.monotonic() < deadline and _nodes_alive(address) < 2:
            time.sleep(2)
        if _nodes_alive(address) < 2:
            pytest.skip(f"Ray could not add a second node here (see {folder / 'nodes.log'})")
        yield address
    finally:
        for node in reversed(nodes):
            _stop(node)
        log.close()


def test_two_node_cluster_gives_the_process_pool_numbers(cluster, tmp_path):
    config = parse_config(dict(TINY))
    pool = run_benchmark(config, tmp_path / "pool", workers=2, show_progress=False)
    via_cluster = run_benchmark(config, tmp_path / "cluster", ray_address=cluster, show_progress=False)
    assert via_cluster["episodes_run"] == pool["episodes_run"] == 4
    for utility in TINY["utilities"]:
        assert via_cluster["efficiency"]["default"][utility]["mean"] == pool["efficiency"]["default"][utility]["mean"]
    assert via_cluster["coverage"] == pool["coverage"]
