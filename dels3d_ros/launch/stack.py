"""The node graph of a stack file brought up as separate processes: its configuration (NodeSpec, StackConfig,
the merged parameters), the supervisor (ProcessStack: bring-up in order, lifecycle transitions, restarts with
back-off, shutdown) and each node's class for one process. rclpy is imported only when a stack starts."""

from __future__ import annotations

import importlib
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from importlib.metadata import entry_points
from pathlib import Path

import yaml

from .processes import LIFECYCLE_NODES, PACKAGE, StopTimeouts, held_signals, node_executable, ros_env, stop_all


def shipped_params(name: str = "stack.yaml") -> Path:
    """A params file the package installs (share/dels3d_ros/params/NAME), else the source tree's."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory(PACKAGE)) / "params" / name
    except (PackageNotFoundError, ValueError):
        return Path(__file__).resolve().parents[2] / "params" / name


def _params_path(written: str, stack_file: Path) -> Path:
    """A stack file's params path: beside the stack file (as the package's name theirs), else from the working
    directory."""
    beside = stack_file.parent / written          # an absolute `written` is itself
    return beside if beside.is_file() else Path(written)


@dataclass
class NodeSpec:
    name: str                         # the executable (and node) name
    params_file: Path | None = None
    parameters: dict = field(default_factory=dict)


@dataclass
class StackConfig:
    nodes: list[NodeSpec]
    restart: bool = False             # restart a node that dies instead of stopping the stack

    @classmethod
    def load(cls, path: Path | None = None) -> StackConfig:
        """Validate a stack YAML (default: the package's params/stack.yaml; keys: nodes [name, params, parameters],
        restart); ValueError names the field."""
        path = Path(path) if path is not None else shipped_params()
        doc = yaml.safe_load(path.read_text())
        if not isinstance(doc, dict) or not isinstance(doc.get("nodes"), list) or not doc["nodes"]:
            raise ValueError(f"{path}: expected a mapping with a non-empty list 'nodes'")
        unknown = set(doc) - {"nodes", "restart"}
        if unknown:
            raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
        nodes = []
        for i, n in enumerate(doc["nodes"]):
            if not isinstance(n, dict) or "name" not in n or set(n) - {"name", "params", "parameters"}:
                raise ValueError(f"{path}: nodes[{i}]: expected keys name, params (file), parameters (mapping)")
            params = _params_path(str(n["params"]), path) if n.get("params") else None
            if params is not None and not params.is_file():
                raise ValueError(f"{path}: nodes[{i}].params: {n['params']} does not exist (neither beside the "
                                 "stack file nor from the working directory)")
            nodes.append(NodeSpec(str(n["name"]), params, dict(n.get("parameters") or {})))
        return cls(nodes, bool(doc.get("restart", False)))


def merged_params(spec: NodeSpec) -> dict:
    """A node's parameters: its params file's with the stack's overrides on top."""
    doc = yaml.safe_load(spec.params_file.read_text()) if spec.params_file else {}
    return {**(doc or {}).get(spec.name, {}).get("ros__parameters", {}), **spec.parameters}


# the weights files each node loads, by parameter -> what a weights folder calls it where the stack names none
WEIGHT_PARAMS = {"pose_cnn": {"weights": "pose_cnn", "segmenter_weights": "segnet"},
                 "pose_gru": {"weights": "pose_gru"},
                 "segmenter": {"weights": "segnet_pose_rnn", "fallback_weights": "segnet"}}


def with_weights(config: StackConfig, folder: Path) -> StackConfig:
    """The stack with every network's weights from `folder`, each file named as the stack names it (or as the
    package does); ValueError names a file that is not there, or models that do not fit together."""
    from ..core.weights import folder_mismatches

    nodes, used = [], []
    for spec in config.nodes:
        params, over = merged_params(spec), {}
        for param, stem in WEIGHT_PARAMS.get(spec.name, {}).items():
            if param == "segmenter_weights" and not params.get("align"):
                continue              # only the alignment segments in pose_cnn
            path = folder / (Path(params[param]).name if params.get(param) else f"{stem}.safetensors")
            if not path.is_file():
                raise ValueError(f"--weights {folder}: no {path.name} for {spec.name}'s {param}")
            over[param] = str(path)
            used.append(path)
        nodes.append(replace(spec, parameters={**spec.parameters, **over}))
    problems = folder_mismatches(used)
    if problems:
        raise ValueError(f"--weights {folder}: its models do not fit together: {'; '.join(problems)}")
    return replace(config, nodes=nodes)


def with_overrides(config: StackConfig, overrides: list[str]) -> StackConfig:
    """The stack with `node.parameter:=value` overrides on top, each value read as YAML (as `ros2 launch` reads
    `key:=value`); ValueError names the item that is not of that form, or names no node or parameter of it."""
    nodes = {spec.name: replace(spec, parameters=dict(spec.parameters)) for spec in config.nodes}
    for item in overrides:
        key, sep, text = item.partition(":=")
        name, dot, param = key.partition(".")
        if not sep or not dot or not name or not param:
            raise ValueError(f"{item!r}: expected node.parameter:=value (e.g. pose_cnn.image_transport:=compressed)")
        if name not in nodes:
            raise ValueError(f"{item!r}: no node {name!r} in the stack ({', '.join(nodes)})")
        known = merged_params(nodes[name])
        if nodes[name].params_file is not None and param not in known:
            raise ValueError(f"{item!r}: {name} has no parameter {param!r} (its params file "
                             f"{nodes[name].params_file} names {', '.join(known)})")
        try:
            value = yaml.safe_load(text) if text else ""
        except yaml.YAMLError as e:
            raise ValueError(f"{item!r}: the value is not YAML: {e}") from None
        # a string parameter keeps its text (a frame named 1, a topic named true), as the params file types it
        nodes[name].parameters[param] = text if isinstance(known.get(param), str) else value
    return replace(config, nodes=list(nodes.values()))


def merged_params_file(spec: NodeSpec, folder: Path, managed: bool = False) -> Path:
    """One ROS params file per node: its params file with the stack's overrides on top (and, for a lifecycle
    node the stack brings up, autostart false)."""
    section = merged_params(spec)
    if managed and spec.name in LIFECYCLE_NODES:
        section["autostart"] = False
    out = folder / f"{spec.name}.yaml"
    out.write_text(yaml.safe_dump({spec.name: {"ros__parameters": section}}))
    return out


def _forward(name: str, stream, keep: deque[str], echo: bool) -> None:
    for line in stream:
        keep.append(line)
        if echo:
            print(f"[{name}] {line}", end="", flush=True)


class BringUpError(RuntimeError):
    """A node of the stack did not come up; the message names it and says why."""


RESTART_MAX_DELAY_S = 30.0
RESTART_RESET_S = 60.0     # a node that ran this long before dying starts again at once (1 s)
LIFECYCLE_STOP_S = 2.0     # on stop, how long the lifecycle nodes have to deactivate and shut down
RESTART_PENDING = " (had died; restart pending)"
RESTARTING = " (had died; restarted, not yet up)"


class ProcessStack:
    """The nodes as child processes: started together, their lifecycle nodes configured (all at once) and
    activated in the stack file's order, restarted or stopped together. BringUpError names a node that did not
    come up. stop() ends every child, whatever it takes (SIGINT, SIGTERM, SIGKILL); a child also ends when this
    process dies (processes.end_with_parent)."""

    def __init__(self, config: StackConfig, folder: Path, echo: bool = True, timeout_s: float = 300.0,
                 timeouts: StopTimeouts | None = None) -> None:
        self.config, self.echo, self.timeouts = config, echo, timeouts or StopTimeouts()
        # each node's latest log lines, for callers that wait for a line
        self.output: dict[str, deque[str]] = {s.name: deque(maxlen=1000) for s in config.nodes}
        self.files = {s.name: merged_params_file(s, folder, managed=True) for s in config.nodes}
        self.env = ros_env()
        self.procs: dict[str, subprocess.Popen] = {}
        self._started: dict[str, float] = {}
        self._restarts: dict[str, int] = {}
        self._restart_at: dict[str, float] = {}
        self.stopping = threading.Event()   # ends watch() run from another thread
        self._readers: list[threading.Thread] = []
        self._lifecycle = None               # the manager's client, kept to shut the nodes down
        self.ended: dict[str, str] = {}      # after stop(): how each child ended
        self.stop_s = 0.0                    # and how long stop() took
        for spec in config.nodes:
            node_executable(spec.name, self.env)     # fail before starting anything
        try:
            for spec in config.nodes:
                self._start(spec.name)
            self._bring_up(timeout_s)
        except BaseException:            # BringUpError, and a Ctrl-C or SIGTERM during the bring-up
            self.stop()
            raise

    def _bring_up(self, timeout_s: float) -> None:
        from .lifecycle_client import ACTIVATE, CONFIGURE, LifecycleClient, TransitionFailed

        managed = self._managed()
        if not managed:
            return
        client = self._lifecycle = LifecycleClient()
        step = "configure"

        def alive(name: str) -> bool:
            return self.procs[name].poll() is None
        try:
            client.change(managed, CONFIGURE, timeout_s, alive)
            step = "activate"
            for name in managed:               # in dependency order: the stack file's
                client.change([name], ACTIVATE, 30.0, alive)
            if self.echo:
                print(f"[stack] active: {', '.join(managed)}", flush=True)
        except TransitionFailed as e:
            raise BringUpError(f"{e.node} failed to {step}: {self._reason(e.node) or e}") from None

    def _managed(self) -> list[str]:
        return [s.name for s in self.config.nodes if s.name in LIFECYCLE_NODES]

    def _reason(self, name: str) -> str:
        """What the node said went wrong: its 'configure failed' or 'error:' line (it may take a moment)."""
        for _ in range(20):
            for line in reversed(list(self.output[name])):
                for mark in ("configure failed: ", "error: "):
                    if mark in line:
                        return line.split(mark, 1)[1].strip()
            time.sleep(0.1)
        return ""

    def wait_for_line(self, name: str, text: str, timeout_s: float) -> bool:
        """Until node `name` has logged a line containing `text` (False after timeout_s or if it exits)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.procs[name].poll() is None:
            if any(text in line for line in list(self.output[name])):
                return True
            time.sleep(0.1)
        return any(text in line for line in list(self.output[name]))

    def _start(self, name: str, autostart: bool = False) -> None:
        exe = node_executable(name, self.env)
        # a restarted lifecycle node brings itself up: the graph around it is running
        extra = ["-p", "autostart:=true"] if autostart and name in LIFECYCLE_NODES else []
        proc = subprocess.Popen([str(exe), "--ros-args", "--params-file", str(self.files[name]), *extra], env=self.env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        reader = threading.Thread(target=_forward, args=(name, proc.stdout, self.output[name], self.echo), daemon=True)
        reader.start()
        self._readers.append(reader)
        self.procs[name] = proc
        self._started[name] = time.monotonic()

    def watch(self, duration: float) -> int:
        """Until duration (0: until stop()): 1 as soon as a node dies without restart, else 0."""
        deadline = time.monotonic() + duration if duration > 0 else None
        while (deadline is None or time.monotonic() < deadline) and not self.stopping.is_set():
            now = time.monotonic()
            for name, proc in list(self.procs.items()):
                if proc.poll() is None or name in self._restart_at:
                    continue
                print(f"[stack] {name} exited with code {proc.returncode}", flush=True)
                if not self.config.restart:
                    return 1
                # back off (1, 2, 4 ... 30 s) so a node that cannot start does not spin; a long run resets it
                n = 1 if now - self._started[name] > RESTART_RESET_S else self._restarts.get(name, 0) + 1
                self._restarts[name] = n
                delay = min(RESTART_MAX_DELAY_S, 2.0 ** (n - 1))
                print(f"[stack] restarting {name} in {delay:g} s (restart {n} in a row)", flush=True)
                self._restart_at[name] = now + delay
            for name, at in list(self._restart_at.items()):
                if now >= at and not self.stopping.is_set():
                    del self._restart_at[name]
                    self._start(name, autostart=True)
            time.sleep(0.2)
        return 0

    def stop(self) -> dict[str, str]:
        """The lifecycle nodes deactivated and shut down (within LIFECYCLE_STOP_S), then every child stopped as
        ros2 launch does (processes.stop_all); how each ended. A signal during it is held until it is done."""
        self.stopping.set()
        t0 = time.monotonic()
        with held_signals():
            self._shut_down_lifecycle()
            # the recorder first (started last): it closes its recording while the graph still runs
            self.ended.update(stop_all(dict(reversed(self.procs.items())), self.timeouts))
            for name in self._restart_at:       # died before the stop (said then), its restart was pending
                self.ended[name] += RESTART_PENDING
            for name, how in self.ended.items():   # a restart the stop caught starting (or failing to, again)
                if (name not in self._restart_at and self._restarts.get(name) and not how.startswith("exit 0")
                        and t0 - self._started[name] < RESTART_RESET_S):
                    self.ended[name] += RESTARTING
            for reader in self._readers:
                reader.join(5.0)          # the nodes' last words are in self.output
        self.stop_s = time.monotonic() - t0
        if self.echo:
            print(f"[stack] stopped in {self.stop_s:.1f} s: "
                  + ", ".join(f"{name} {how}" for name, how in self.ended.items()), flush=True)
        return self.ended

    @property
    def stopped_cleanly(self) -> bool:
        """Every child ended with code 0 or on the first signal, SIGINT (one still starting has no handler yet);
        one that died before and was to be restarted, or was being restarted, does not count (restart: true
        expects deaths; a restart caught starting by the stop may fail its start as the last one did)."""
        return all(how.startswith("exit 0") or how == "SIGINT after SIGINT"
                   or how.endswith((RESTART_PENDING, RESTARTING)) for how in self.ended.values())

    def _shut_down_lifecycle(self) -> None:
        from .lifecycle_client import DEACTIVATE, SHUTDOWN, TransitionFailed

        client, self._lifecycle = self._lifecycle, None
        if client is None:
            return
        deadline = time.monotonic() + LIFECYCLE_STOP_S
        try:
            for transition in (DEACTIVATE, SHUTDOWN):
                alive = [n for n in self._managed() if self.procs[n].poll() is None and n not in self._restart_at]
                client.change(alive, transition, max(0.0, deadline - time.monotonic()),
                              lambda n: self.procs[n].poll() is None)
        except TransitionFailed as e:     # a node that is not active, or busy: the signals below end it
            if self.echo:
                print(f"[stack] lifecycle shutdown: {e}; stopping with signals", flush=True)
        finally:
            client.close()


def node_class(name: str):
    """The Node class behind an executable: its module's NODE attribute."""
    target = next(e.value for e in entry_points(group="console_scripts")
                  if e.name == name and e.value.startswith("dels3d_ros.nodes."))
    return importlib.import_module(target.split(":")[0]).NODE


