"""Screenshots of the MLflow UI on a fresh store: the UI root, the study's runs (the link
``harness grid`` and ``harness ui`` print) and a run's metrics tab (docs/ui/README.md).

    .venv/bin/python docs/ui/screenshots.py [--home DIR] [--out docs/ui]

Runs ``harness grid ablations/smoke.yaml`` into a temporary HARNESS_HOME (or reuses the
store of ``--home`` when it has one), starts ``harness ui`` on a free port, drives a
headless Chromium (Debian's ``chromium``) over the DevTools protocol (aiohttp's websocket
client), writes ``root.png``, ``runs.png`` and ``run_metrics.png``, and stops the UI.
The MLflow Assistant panel, which MLflow opens on a browser's first visit, is kept shut
(its localStorage keys set first); nothing else of the UI's state is touched: each page is
what its link opens.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import aiohttp

ROOT = Path(__file__).resolve().parents[2]
HARNESS = [sys.executable, "-m", "harness_cli"]
SIZE = (1600, 1000)
#: MLflow's useLocalStorage keys (``<key>_v<version>``): the Assistant panel stays shut
LOCAL_STORAGE = {"mlflow.assistant.fab.autoOpenedOnFirstLoad_v1": "true",
                 "mlflow.assistant.panelOpen_v1": "false"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5):
                return
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.5)


class Page:
    """One Chromium tab over the DevTools protocol."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws, self.next_id = ws, 0

    async def call(self, method: str, **params: object) -> dict:
        self.next_id += 1
        await self.ws.send_str(json.dumps({"id": self.next_id, "method": method,
                                           "params": params}))
        while True:
            msg = json.loads((await self.ws.receive()).data)
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    async def js(self, expr: str) -> object:
        out = await self.call("Runtime.evaluate", expression=expr, returnByValue=True)
        return out.get("result", {}).get("value")

    async def open(self, url: str, text: str, settle: float = 3.0) -> None:
        """Go to ``url`` and wait until the page shows ``text`` (then ``settle`` s)."""
        await self.call("Page.navigate", url=url)
        end = time.monotonic() + 60
        while not await self.js(f"document.body && document.body.innerText.includes("
                                f"{json.dumps(text)})"):
            if time.monotonic() > end:
                raise TimeoutError(f"{url}: no {text!r} on the page after 60 s")
            await asyncio.sleep(0.5)
        await asyncio.sleep(settle)

    async def shot(self, path: Path) -> None:
        data = await self.call("Page.captureScreenshot", format="png")
        path.write_bytes(base64.b64decode(data["data"]))
        print(f"{path} ({path.stat().st_size // 1024} KB)", file=sys.stderr)


async def _shoot(devtools: int, base: str, study: str, run_url: str, out: Path) -> None:
    with urllib.request.urlopen(f"http://127.0.0.1:{devtools}/json/list") as r:
        ws_url = next(t["webSocketDebuggerUrl"] for t in json.load(r) if t["type"] == "page")
    async with aiohttp.ClientSession() as session, session.ws_connect(
            ws_url, max_msg_size=0) as ws:
        page = Page(ws)
        await page.call("Page.enable")
        await page.call("Emulation.setDeviceMetricsOverride", width=SIZE[0], height=SIZE[1],
                        deviceScaleFactor=1, mobile=False)
        await page.open(base + "/", "MLflow", settle=1)
        await page.js(";".join(f"localStorage.setItem({json.dumps(k)}, {json.dumps(v)})"
                               for k, v in LOCAL_STORAGE.items()))
        await page.call("Page.reload")  # the hash links below keep the page: loaded once
        await page.open(base + "/", "MLflow", settle=1)
        await page.open(base + "/#/?workflowType=machine_learning", "Recent Experiments")
        await page.shot(out / "root.png")
        await page.open(study, "matching runs")
        await page.shot(out / "runs.png")
        await page.open(run_url, "final_eval", settle=5)
        await page.shot(out / "run_metrics.png")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--home", type=Path, default=None,
                        help="HARNESS_HOME to use (default: a temporary one, removed after)")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "ui")
    args = parser.parse_args()
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        print("no chromium here: apt-get install -y chromium", file=sys.stderr)
        return 2
    home = args.home or Path(tempfile.mkdtemp(prefix="harness-ui-"))
    env = {**os.environ, "HARNESS_HOME": str(home)}
    env.pop("MLFLOW_TRACKING_URI", None)
    if not (home / "mlflow.db").exists():
        subprocess.run([*HARNESS, "grid", "ablations/smoke.yaml", "--no-progress"],
                       cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    port, devtools = _free_port(), _free_port()
    base = f"http://127.0.0.1:{port}"
    ui = subprocess.Popen([*HARNESS, "ui", "--port", str(port)], cwd=ROOT, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          start_new_session=True)
    profile = Path(tempfile.mkdtemp(prefix="harness-ui-chromium-"))
    chrome = None
    try:
        study = ""
        assert ui.stderr is not None
        for line in ui.stderr:  # harness ui prints each experiment's study link
            found = re.search(r"smoke: (http\S+)", line)
            if found:
                study = found.group(1)
                break
        # the rest (the server's log) read and dropped: a full pipe would stall the server
        threading.Thread(target=ui.stderr.read, daemon=True).start()
        _wait_http(base + "/health", 120)
        run_url = _run_url(home, base)
        chrome = subprocess.Popen(
            [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             f"--remote-debugging-port={devtools}", f"--user-data-dir={profile}",
             f"--window-size={SIZE[0]},{SIZE[1]}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _wait_http(f"http://127.0.0.1:{devtools}/json/version", 60)
        args.out.mkdir(parents=True, exist_ok=True)
        asyncio.run(_shoot(devtools, base, study, run_url, args.out))
    finally:
        if chrome is not None:
            chrome.terminate()
            chrome.wait(timeout=30)
        os.kill(ui.pid, signal.SIGTERM)  # harness ui stops its server's process group
        ui.wait(timeout=60)
        shutil.rmtree(profile, ignore_errors=True)
        if args.home is None:
            shutil.rmtree(home, ignore_errors=True)
    return 0


def _run_url(home: Path, base: str) -> str:
    """The metrics tab of the study's first member run (sac, dynamic, all, seed 0)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{home / 'mlflow.db'}")
    exp = client.get_experiment_by_name("smoke")
    (run,) = client.search_runs([exp.experiment_id],
                                "tags.algo = 'sac' and tags.strategy = 'dynamic' "
                                "and tags.reward = 'all'", max_results=1)
    return (f"{base}/#/experiments/{exp.experiment_id}/runs/{run.info.run_id}/model-metrics"
            "?workflowType=machine_learning")


if __name__ == "__main__":
    sys.exit(main())
