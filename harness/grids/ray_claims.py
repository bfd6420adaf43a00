"""One owner per configuration across the hosts of a Ray cluster: a claim registry in a
named, detached Ray actor, leased and renewed by each driver.

The flock claims of :mod:`harness.ownership` hold for the drivers that share one
``HARNESS_HOME``; drivers on different hosts of one cluster do not. With
``--backend ray --ray-address ADDR`` the driver also claims each configuration in the
cluster's registry: the actor ``harness-claims`` (namespace ``harness``, detached, no CPU,
pinned to the head node so that losing a worker node loses no claim). A claim is a lease
of :data:`LEASE_S` seconds that the driver renews every third of it from a thread; a
driver that dies however it dies (kill -9, its host lost) stops renewing and its claims
lapse after the lease, so a dead driver never blocks a configuration for longer than
that. The registry keeps time on its own clock (``time.monotonic`` of the actor), so the
hosts' clocks do not matter. A second driver finds the configuration claimed and reports
it "running elsewhere" (``claimed by pid@host since … (ray registry)``), as for a flock.

What it does not cover: drivers of different Ray clusters (each has its own registry),
and a driver that stalls for longer than the lease (its claims lapse while it still
trains; it says so on stderr when it next renews).
"""

from __future__ import annotations

import sys
import threading
import time
import uuid
from typing import Any

from harness.ownership import Claims, add_holder_lookup, holder_text, remove_holder_lookup

ACTOR_NAME = "harness-claims"
NAMESPACE = "harness"
LEASE_S = 30.0  # how long a dead driver's claims block a configuration at most
HEAD_RESOURCE = "node:__internal_head__"  # Ray's resource of the head node


class ClaimRegistry:
    """The registry (the body of the actor): key → (owner, holder text, lease end)."""

    def __init__(self) -> None:
        self.claims: dict[str, tuple[str, str, float]] = {}

    def _live(self, key: str) -> tuple[str, str, float] | None:
        entry = self.claims.get(key)
        if entry is not None and entry[2] < time.monotonic():
            del self.claims[key]  # lapsed: its driver stopped renewing
            return None
        return entry

    def claim(self, owner: str, text: str, keys: list[str], lease_s: float) -> bool:
        """Claim every one of ``keys`` for ``owner`` or none of them."""
        if any((e := self._live(k)) is not None and e[0] != owner for k in keys):
            return False
        until = time.monotonic() + lease_s
        for key in keys:
            self.claims[key] = (owner, text, until)
        return True

    def renew(self, owner: str, keys: list[str], lease_s: float) -> list[str]:
        """Extend ``owner``'s leases on ``keys``; the keys it no longer holds (lapsed and
        perhaps taken by another driver)."""
        until, lost = time.monotonic() + lease_s, []
        for key in keys:
            entry = self._live(key)
            if entry is None or entry[0] != owner:
                lost.append(key)
            else:
                self.claims[key] = (owner, entry[1], until)
        return lost

    def release(self, owner: str, keys: list[str]) -> None:
        """Give ``owner``'s claims on ``keys`` up."""
        for key in keys:
            entry = self.claims.get(key)
            if entry is not None and entry[0] == owner:
                del self.claims[key]

    def holder(self, key: str) -> str | None:
        """Who holds ``key`` now, None when nobody does."""
        entry = self._live(key)
        return None if entry is None else entry[1]


def registry(ray: Any) -> Any:
    """The cluster's registry actor (created on the head node the first time)."""
    actor = ray.remote(num_cpus=0, max_restarts=0)(ClaimRegistry)
    options: dict[str, Any] = dict(name=ACTOR_NAME, namespace=NAMESPACE, lifetime="detached",
                                   get_if_exists=True)
    if ray.cluster_resources().get(HEAD_RESOURCE):
        options["resources"] = {HEAD_RESOURCE: 0.001}
    return actor.options(**options).remote()


class RayClaims(Claims):
    """:class:`~harness.ownership.Claims` that also hold in the cluster's registry:
    a key is held when both the local flock and the registry's lease are this driver's."""

    def __init__(self, experiment: str, ray: Any, lease_s: float = LEASE_S) -> None:
        super().__init__(experiment)
        self.ray, self.lease_s, self.experiment = ray, lease_s, experiment
        self.owner = uuid.uuid4().hex
        self.actor = registry(ray)
        self.remote: set[str] = set()  # keys this driver holds in the registry
        self._lock = threading.Lock()  # the renewing thread reads ``remote``
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._renew_loop, daemon=True,
                                        name="renew-claims")
        self._thread.start()
        add_holder_lookup(self._holder)

    def _key(self, key: str) -> str:
        return f"{self.experiment}/{key}"

    def _take(self, key: str) -> bool:
        if key in self.held:
            return True
        if not super()._take(key):
            return False
        text = holder_text().strip() + " (ray registry)"
        if not self.ray.get(self.actor.claim.remote(self.owner, text, [self._key(key)],
                                                   self.lease_s)):
            super().release(key)
            return False
        with self._lock:
            self.remote.add(key)
        return True

    def release(self, key: str) -> None:
        """Give the claim up, in the registry and locally."""
        if key in self.remote:
            with self._lock:
                self.remote.discard(key)
            self.ray.get(self.actor.release.remote(self.owner, [self._key(key)]))
        super().release(key)

    def _holder(self, experiment: str, key: str) -> str | None:
        if experiment != self.experiment:
            return None
        return self.ray.get(self.actor.holder.remote(f"{experiment}/{key}"))

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.lease_s / 3):
            with self._lock:
                keys = sorted(self.remote)
            if not keys:
                continue
            try:
                lost = self.ray.get(self.actor.renew.remote(
                    self.owner, [self._key(k) for k in keys], self.lease_s), timeout=self.lease_s)
            except Exception as exc:  # the head is gone: nothing to renew against
                print(f"warning: claim registry: {type(exc).__name__}: {exc}".splitlines()[0],
                      file=sys.stderr)
                continue
            if lost:
                print(f"warning: {len(lost)} claim(s) lapsed (this driver stalled for longer "
                      f"than {self.lease_s:g} s): {', '.join(lost)}", file=sys.stderr)

    def close(self) -> None:
        """Release every claim and stop renewing."""
        self._stop.set()
        remove_holder_lookup(self._holder)
        try:
            super().close()
        except Exception as exc:  # the cluster went away first: the leases lapse alone
            print(f"warning: claim registry: {type(exc).__name__}: {exc}".splitlines()[0],
                  file=sys.stderr)
            for key in list(self.held):
                Claims.release(self, key)

