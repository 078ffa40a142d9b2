import contextlib
import os
import random
import sys

import pytest

from dels3d_ros.nodes.dds import use_project_profile

# Keep DDS traffic on loopback and apart from other test runs on this machine, and each pytest-xdist worker
# (gw0, gw1, ...: they inherit the controller's environment) on a domain of its own.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def _claim_domains() -> str:
    """A first domain of four (one per xdist worker) that no other test run on this machine holds: a lock file
    per block, held until this process ends. Two runs on one domain answer each other's services (a stack
    configured another run's renderer, in a fresh clone's suite beside a second one)."""
    import fcntl

    blocks = list(range(1, 98, 4))
    random.Random(os.getpid()).shuffle(blocks)
    for base in blocks:
        lock = open(f"/tmp/dels3d-test-domains-{base}.lock", "w")     # noqa: SIM115 (held for the run)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        _HELD.append(lock)
        return str(base)
    raise RuntimeError("every block of test ROS domains (1-100) is held by another test run on this machine")


_HELD: list = []
if "DELS3D_TEST_DOMAIN_BASE" not in os.environ:      # the controller; its workers inherit the choice
    os.environ["DELS3D_TEST_DOMAIN_BASE"] = os.environ.get("ROS_DOMAIN_ID") or _claim_domains()
os.environ["ROS_DOMAIN_ID"] = str(int(os.environ["DELS3D_TEST_DOMAIN_BASE"])
                                  + int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:] or 0))
# Under pytest-xdist the workers fill the cores: one torch thread each, here and in the processes tests start
# (unless a test asks for more), or OpenMP's spinning threads starve each other.
if "PYTEST_XDIST_WORKER" in os.environ:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
# The same Fast DDS profile as the project's processes, for this process's test nodes too.
use_project_profile()
# The ament index must see this venv (the Makefile exports it; plain `pytest` may not have it).
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)


@pytest.fixture(scope="session")
def small_map(tmp_path_factory):
    """A 120 m street-grid map in 30 m tiles, written once per test session."""
    from dels3d_ros.cli.map_cmd import write_simple_map

    path = tmp_path_factory.mktemp("maps") / "small"
    write_simple_map(path, points=60_000, extent=120.0, tile_size=30.0, seed=1)
    return path


@contextlib.contextmanager
def made_once(tmp_path_factory, name: str):
    """A path under the test run's temporary root that every pytest-xdist worker shares, held under a file lock
    while it is made: the first worker makes what is there, the others wait for it and reuse it."""
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if "PYTEST_XDIST_WORKER" in os.environ:
        root = root.parent                    # the run's root, above each worker's own basetemp
    path = root / "shared" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(path) + ".lock"):
        yield path


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """SynthTown `tiny`, seed 0, generated once per test run (about 20 s) and shared by the workers."""
    from dels3d_ros.cli.synth_cmd import ensure_dataset

    with made_once(tmp_path_factory, "tiny") as path:
        return ensure_dataset("tiny", 0, path, quiet=True)


@pytest.fixture(scope="session")
def drive_bag(tiny_dataset, tmp_path_factory):
    """The tiny dataset's test round exported as a rosbag2/MCAP drive bag, once per test run."""
    import subprocess

    with made_once(tmp_path_factory, "drive") as out:
        if not (out / "metadata.yaml").is_file():
            subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "bag", "export", str(tiny_dataset), "--out",
                            str(out)], check=True, capture_output=True, timeout=300)
        return out


@pytest.fixture(scope="module", autouse=True)
def no_process_left_behind(request):
    """A test module must stop every process it started: one left running joins the next module's graph (same
    ROS domain, same node names). Whatever is left is killed, and the module's last test is failed for it."""
    import psutil

    yield
    me = psutil.Process()
    left = []
    for child in me.children(recursive=True):
        try:
            if child.status() != psutil.STATUS_ZOMBIE and "dels3d" in " ".join(child.cmdline()):
                left.append(child)
        except psutil.Error:
            continue
    for child in left:
        with contextlib.suppress(psutil.Error):
            child.kill()
    if left:
        names = []
        for child in left:
            with contextlib.suppress(psutil.Error):
                names.append(" ".join(child.cmdline())[:160])
        pytest.fail(f"{request.module.__name__} left processes running: {names}", pytrace=False)


# The slowest modules first: with several workers (`make test`), the suite ends when its last long module does.
SLOW_MODULES_FIRST = ("test_train_cmd.py", "test_restarts.py", "test_end_to_end.py", "test_cli.py", "test_colcon.py",
                      "test_importers.py", "test_pose_nodes_dds.py", "test_synthtown.py", "test_pose_gru.py",
                      "test_two_hosts.py", "test_stack.py", "test_city.py")


def pytest_collection_modifyitems(items):
    # tests by kind: a module marked graph (real nodes over DDS) or tools (the CLI, other processes) says so in
    # its pytestmark; every other test is a unit test (`make test-unit`), which the fixture below holds to it
    for item in items:
        if not any(item.get_closest_marker(kind) for kind in ("graph", "tools", "bench")):
            item.add_marker(pytest.mark.unit)
    rank = {name: i for i, name in enumerate(SLOW_MODULES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))     # stable: each module keeps its order


@pytest.fixture(autouse=True)
def unit_tests_start_no_process(request, monkeypatch):
    """A unit test that starts one of this project's processes (a node, the CLI) or a ROS context fails, naming
    the marker its module should carry (the session's shared fixtures, made before it, may; so may libraries'
    own helpers: ldconfig, a spawned worker)."""
    if request.node.get_closest_marker("unit") is None:
        return
    import subprocess

    import rclpy

    def refuse(what: str) -> None:
        raise AssertionError(f"a unit test started {what}: mark {request.module.__name__} with "
                             "`pytestmark = pytest.mark.graph` (nodes over DDS) or `.tools` (processes)")
    popen = subprocess.Popen.__init__

    def guarded_popen(self, args, *rest, **kwargs):
        if "dels3d" in str(args):
            refuse(f"a process ({args})")
        popen(self, args, *rest, **kwargs)
    monkeypatch.setattr(subprocess.Popen, "__init__", guarded_popen)
    monkeypatch.setattr(rclpy, "init", lambda *a, **k: refuse("a ROS context"))
