"""How long Ray waits for a node to register, by ``RAY_raylet_start_wait_time_s``.

Ray's ``ray/_private/node.py`` gives a starting node 30 s (a literal) between calls of
``ray._private.services.get_node``; each call is itself a C++ wait of
``RAY_raylet_start_wait_time_s`` (the GCS client's retry). This asks a local Ray for a
node id that never registers, once per value (a fresh process each: Ray reads the
variable once per process), and prints how long ``get_node`` waited. The harness sets
the variable to 120 (``harness/grids/pools.py``; docs/cluster.md).

    .venv/bin/python benchmarks/ray_start_wait.py            # 4 and 8 s
    .venv/bin/python benchmarks/ray_start_wait.py 4 unset    # unset: Ray's default
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

PROBE = """
import time, ray
from ray._private import services
ray.init(num_cpus=1, include_dashboard=False, logging_level="ERROR", _temp_dir=TEMP)
t = time.time()
try:
    services.get_node(ray.get_runtime_context().gcs_address, "ab" * 28)
except Exception:
    pass
print(f"{time.time() - t:.1f}")
ray.shutdown()
"""


def waited(value: str) -> str:
    """Seconds ``get_node`` waited for a node that never registers, at ``value``."""
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS",)}
    env.pop("RAY_raylet_start_wait_time_s", None)
    if value != "unset":
        env["RAY_raylet_start_wait_time_s"] = value
    with tempfile.TemporaryDirectory(prefix="rw", dir="/tmp") as temp:
        out = subprocess.run([sys.executable, "-c", f"TEMP = {temp!r}\n" + PROBE], env=env,
                             capture_output=True, text=True, timeout=600)
    return out.stdout.strip().splitlines()[-1] if out.stdout.strip() else out.stderr[-300:]


def main(values: list[str]) -> None:
    """Print one line per value: the variable and the wait measured."""
    for value in values or ["4", "8"]:
        print(f"RAY_raylet_start_wait_time_s={value}: get_node waited {waited(value)} s",
              flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
