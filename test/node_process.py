"""A node executable started as its own process, its merged output collected by a thread."""

import subprocess
import threading
import time

from dels3d_ros.cli.processes import start_node


class NodeProcess:
    def __init__(self, name: str, params: dict):
        self.p = start_node(name, params, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(self.p.stdout), daemon=True).start()

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_for(self, text: str, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output:
                return True
            if self.p.poll() is not None:
                time.sleep(0.2)
                return text in self.output
            time.sleep(0.05)
        return False
