"""A page opened in headless Chromium (Debian's `chromium`), and JavaScript evaluated in it once it has loaded,
over the DevTools protocol: how a test sees a report as a reader's browser shows it."""

import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

from websockets.sync.client import connect


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def evaluate_in_page(page: Path, expression: str, timeout_s: float = 60.0):
    """The value of `expression` (not null) in `page` once it has loaded (images included)."""
    # chromium's helper processes may still write the profile as it goes: its group is killed, leftovers ignored
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        args = ["--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={profile}",
                "--remote-debugging-port=0"]
        browser = subprocess.Popen([chromium(), *args, page.resolve().as_uri()], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            port_file, deadline = Path(profile) / "DevToolsActivePort", time.monotonic() + timeout_s
            while not port_file.exists() or not port_file.read_text().strip():
                assert time.monotonic() < deadline and browser.poll() is None, "chromium did not start"
                time.sleep(0.1)
            port, target = port_file.read_text().split()[0], None
            while target is None:          # the page's own target (a first about:blank may come before it)
                assert time.monotonic() < deadline, "chromium never opened the page"
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as answer:
                    target = next((t for t in json.load(answer) if t["url"] == page.resolve().as_uri()), None)
                time.sleep(0.1)
            with connect(target["webSocketDebuggerUrl"], open_timeout=10, max_size=None) as ws:
                # polled: the target can still hold the blank page it started with, whose context then goes
                script = (f"location.href === {json.dumps(page.resolve().as_uri())} && document.readyState === "
                          f"'complete' ? ({expression}) : null")
                for n in itertools.count(1):
                    ws.send(json.dumps({"id": n, "method": "Runtime.evaluate", "params": {
                        "expression": script, "returnByValue": True}}))
                    answer = json.loads(ws.recv(timeout=timeout_s))
                    while answer.get("id") != n:
                        answer = json.loads(ws.recv(timeout=timeout_s))
                    value = answer.get("result", {}).get("result", {}).get("value")
                    if value is not None:
                        return value
                    assert time.monotonic() < deadline, f"the page never loaded: {answer}"
                    time.sleep(0.1)
        finally:
            os.killpg(browser.pid, signal.SIGKILL)
            browser.wait(10)
