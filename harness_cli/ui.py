"""``harness ui``: the MLflow UI on the project's store, on 127.0.0.1."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from typing import Any

from harness_cli.common import ENVIRONMENT, add_command


def cmd_ui(args: argparse.Namespace) -> int:
    """Serve the MLflow UI until Ctrl-C or SIGTERM; the server's exit status."""
    from harness.contract import resolve_tracking_uri
    from harness.store.client import client, sqlite_path, store_exists
    from harness.store.ui_links import ui_links

    uri = resolve_tracking_uri()
    db = sqlite_path(uri)
    if db is not None and not db.exists():  # created by the harness, not by MLflow's
        client(uri)  # server, so its Default experiment keeps its artifacts inside it
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
           "--host", "127.0.0.1", "--port", str(args.port), "--workers", "1"]
    if db is not None:  # the artifacts of experiments the UI creates: inside the store
        cmd += ["--default-artifact-root", (db.parent / "artifacts").as_uri()]
    base = f"http://127.0.0.1:{args.port}"
    print(f"MLflow UI on {base} for {uri}", file=sys.stderr)
    if store_exists(uri):  # each experiment's runs table (not MLflow 3's GenAI overview)
        for name, url in ui_links(base, uri):
            print(f"  {name}: {url}", file=sys.stderr)
    # The server (and its workers) in a process group of their own, stopped as a group on
    # SIGTERM/SIGINT: nothing is left listening when `harness ui` ends.
    # One request worker (--workers 1) and no job runner: MLflow 3's runs GenAI jobs
    # (scorers, trace roll-ups) in a pool of processes of ~280 MB each, which the
    # harness's training runs never use.
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    server = subprocess.Popen(cmd, start_new_session=True, env=env)

    def stop(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(signum)

    signal.signal(signal.SIGTERM, stop)
    try:
        return server.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        _stop_group(server)


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group of ``proc``, then SIGKILL whatever is left of it."""
    for sig, grace in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:  # the group is empty: done
            break
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            pass
        time.sleep(0.2)  # the server's workers leave after their master


def register(sub: Any) -> None:
    """Add ``ui`` to the ``harness`` parser's subcommands."""
    ui = add_command(sub, "ui", "open the MLflow UI on the project's store (127.0.0.1)",
                     "Serve the MLflow UI on 127.0.0.1 for the store and print each "
                     "experiment's runs table; Ctrl-C (or SIGTERM) stops the server and its "
                     "workers.",
                     "exit statuses:\n  0  stopped by Ctrl-C or SIGTERM\n  N  the MLflow "
                     "server's own exit status\n\n" + ENVIRONMENT)
    ui.add_argument("--port", type=int, default=5000, help="port on 127.0.0.1")
    ui.set_defaults(func=cmd_ui)
