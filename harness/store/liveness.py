"""Whether a run's process is alive: a signal 0 to its pid on this host, and its
``/proc`` command line to tell our process from a reused pid of another program."""

from __future__ import annotations

import os
import socket
from pathlib import Path


def process_alive(host: str, pid: str) -> bool | None:
    """True/False when the run's process is on this host; None when it is elsewhere."""
    if host != socket.gethostname() or not pid.isdigit():
        return None
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie or a reused pid of another program is not our run.
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return True
    return b"python" in cmdline or b"ray" in cmdline

