"""A page opened in headless Chromium (Debian's `chromium`), and JavaScript evaluated in it once it has loaded,
over the DevTools protocol: how a test sees a report as a reader's browser shows it."""

import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

from websockets.sync.client import connect


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def evaluate_in_page(page: Path, expression: str, timeout_s: float = 60.0):
    """The value of `expression` in `page` after its load event (images included)."""
    with tempfile.TemporaryDirectory() as profile:
        args = ["--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={profile}",
                "--remote-debugging-port=0"]
        browser = subprocess.Popen([chromium(), *args, page.resolve().as_uri()], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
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
                # wait for the load event (images loaded or failed), then evaluate
                script = ("new Promise(r => document.readyState === 'complete' ? r() : "
                          f"addEventListener('load', () => r())).then(() => ({expression}))")
                ws.send(json.dumps({"id": 1, "method": "Runtime.evaluate", "params": {
                    "expression": script, "awaitPromise": True, "returnByValue": True}}))
                while True:
                    answer = json.loads(ws.recv(timeout=timeout_s))
                    if answer.get("id") == 1:
                        return answer["result"]["result"].get("value")
        finally:
            browser.kill()
            browser.wait(10)
