"""A free TCP port for the tests that start a server (the MLflow UI, a Ray head): a fixed
port collides with a second suite running beside this one."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A port on 127.0.0.1 that nothing listens on now (the OS's pick)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]
