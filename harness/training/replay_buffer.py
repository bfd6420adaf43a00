"""One uniform replay buffer per member, stored member first (``[K, N, ...]``).

Members add transitions only while they are active (a paused, finished or failed member
adds nothing), so each keeps its own fill and cursor; each samples with its own
generator (``harness.training.ensemble.per_member``), so what member k samples does not depend on
the other members. Capacity is ``min(buffer_size, episodes × max_steps)``: a run can never
hold more transitions than it makes.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.training.ensemble import per_member

FIELDS = {"obs": "obs_dim", "action": "act_dim", "reward": None, "terminated": None,
          "next_obs": "obs_dim"}


class MemberReplay:
    """K ring buffers of (s, a, r, terminated, s') in shared tensors (and g(s'), the
    guide's action at s', with ``next_guide``)."""

    def __init__(self, members: int, capacity: int, obs_dim: int, act_dim: int,
                 device: torch.device | str, next_guide: bool = False) -> None:
        dims = {"obs_dim": obs_dim, "act_dim": act_dim}
        self.k, self.capacity, self.device = members, capacity, torch.device(device)
        # next_guide: the guide's action at s' (bootstrap_guide, docs/remedies.md)
        fields = {**FIELDS, **({"next_guide": "act_dim"} if next_guide else {})}
        self.data = {name: torch.zeros((members, capacity, dims[d]) if d else (members, capacity),
                                       device=self.device)
                     for name, d in fields.items()}
        self._offsets = (torch.arange(members, device=self.device) * capacity).unsqueeze(1)
        # Each store seen as one table [K·capacity, ...] (views: restores write the stores
        # in place, so they stay valid), and each sample's shape, built once.
        self._tables = {name: store.view(members * capacity, -1)
                        for name, store in self.data.items()}
        self.size = torch.zeros(members, dtype=torch.long)  # on the CPU: read every update
        self.cursor = torch.zeros(members, dtype=torch.long)

    def add(self, frame: dict[str, torch.Tensor], active: torch.Tensor) -> None:
        """Append one transition (``[K, ...]`` per field) for each active member."""
        rows = torch.nonzero(active.cpu(), as_tuple=False).flatten()
        if rows.numel() == 0:
            return
        pos = self.cursor[rows]
        dev_rows, dev_pos = rows.to(self.device), pos.to(self.device)
        for name, store in self.data.items():
            store[dev_rows, dev_pos] = frame[name][dev_rows].to(store.dtype)
        self.cursor[rows] = (pos + 1) % self.capacity
        self.size[rows] = torch.clamp(self.size[rows] + 1, max=self.capacity)

    def sample(self, batch: int, active: Sequence[bool],
               gens: Sequence[torch.Generator]) -> dict[str, torch.Tensor]:
        """``batch`` transitions per member, ``[K, batch, ...]`` (inactive members: row 0)."""
        idx = per_member(gens, active, (batch,), self.device, kind="index",
                         high=self.size.tolist())
        # Member k's row i is row k·capacity + i of the buffer seen as one table: a single
        # index_select per field copies the same values as store[members, idx] at about
        # half the cost of advanced indexing.
        rows = idx.add_(self._offsets).view(-1)
        return {name: table.index_select(0, rows).view(self.k, batch, *store.shape[2:])
                for (name, table), store in zip(self._tables.items(), self.data.values(),
                                                strict=True)}

    def state_dict(self) -> dict[str, object]:
        """The filled part of every buffer, with fills and cursors."""
        fill = int(self.size.max())
        return {"data": {n: s[:, :fill].to("cpu", copy=True) for n, s in self.data.items()},
                "size": self.size.clone(), "cursor": self.cursor.clone()}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` onto this buffer's device."""
        data = state["data"]
        for name, store in self.data.items():
            saved = data[name]  # type: ignore[index]
            store[:, :saved.shape[1]] = saved.to(self.device)
        self.size.copy_(state["size"])  # type: ignore[arg-type]
        self.cursor.copy_(state["cursor"])  # type: ignore[arg-type]
