"""K stacked TorchRL loss modules' parameters, kept as the native learners keep theirs.

``TensorDict.from_modules(*losses)`` stacks K members' loss modules into one TensorDict of
``[K, ...]`` leaves, grouped by the loss's top-level keys (``actor_network_params``,
``qvalue_network_params``, ``target_…``, ``log_alpha``, buffers). :class:`FlatLayout`
stores each top-level block of trainable leaves, and each ``target_<block>``, as one flat
``[K, P]`` tensor (member first, each row padded to whole ``MEMBER_BLOCK``s as
``harness.training.ensemble`` pads its rows), so that everything the loop does to a
native learner's parameters — the member-masked Adam, the soft update's one ``lerp_``,
checkpoints, saving one member's actor row — works unchanged. :meth:`FlatLayout.params`
rebuilds the stacked TensorDict the loss reads from views of the flat rows (no copy), so
gradients land in the flat tensors. Leaves that are not trained (action bounds, γ, a
fixed log α) are kept as they were stacked: they follow from the members' configs. A
trained block's buffers (BatchRenorm's running statistics and step counters) are its
*state*: ``[K, S]`` rows, one per block and dtype (``state``, persistent buffers: in the
learner's ``state_dict`` and so in checkpoints, in no optimiser group); :meth:`FlatLayout.
params` reads them from a :meth:`FlatLayout.state_copy` that a forward may write into, and
:meth:`FlatLayout.commit_state` keeps the written rows of the members in a mask. A
*tied* target (the factory's ``tied``: a loss built with a target it is not to have, e.g.
SAC's actor) is its online block, detached: TorchRL's own fallback for a missing target
reads ``.data``, which vmap refuses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import nn

from harness.training.ensemble import MEMBER_BLOCK

TARGET_PREFIX = "target_"  # TorchRL's name for a block's target copy


@dataclass(frozen=True)
class Leaf:
    """One tensor of a block: its key inside the block (``()`` for a top-level tensor),
    its per-member shape and its offset in the block's flat row."""

    key: tuple[str, ...]
    shape: tuple[int, ...]
    offset: int

    @property
    def numel(self) -> int:
        """Elements per member."""
        return math.prod(self.shape)


def _leaves(stacked: TensorDictBase, top: str) -> list[tuple[tuple[str, ...], torch.Tensor]]:
    value = stacked.get(top)
    if isinstance(value, TensorDictBase):
        return [((key,) if isinstance(key, str) else tuple(key), t)
                for key, t in value.items(True, True)]
    return [((), value)]


def _trained(v: torch.Tensor) -> bool:
    return isinstance(v, nn.Parameter) and v.requires_grad


class FlatLayout(nn.Module):
    """The stacked members' parameter blocks as flat ``[K, P]`` rows (module docstring).

    ``blocks[name].flat`` is an ``nn.Parameter``: trainable for a block of the loss's
    parameters, frozen for its ``target_`` copy. ``constants`` holds the other stacked
    leaves (not checkpointed: they follow from the configs).
    """

    def __init__(self, stacked: TensorDictBase, device: torch.device,
                 tied: frozenset[str] = frozenset()) -> None:
        super().__init__()
        self.tied = tied  # target blocks that are their online block, detached (no copy)
        self.k = stacked.batch_size[0]
        self.skeleton = stacked.detach().empty(recurse=True).to(device)  # nested batch sizes
        self.specs: dict[str, list[Leaf]] = {}
        self.blocks = nn.ParameterDict()
        self.constants: dict[tuple[str, ...], torch.Tensor] = {}
        # A trained block's buffers (BatchRenorm's running statistics): the block's state.
        self.state_specs: dict[str, tuple[str, list[Leaf]]] = {}  # name → (its block, leaves)
        self.state = nn.Module()  # name → [K, S] rows, one per block and dtype (persistent)
        tops = list(stacked.keys())
        trained = {t for t in tops
                   if any(_trained(v) for _, v in _leaves(stacked, t))}
        for top in tops:
            leaves = _leaves(stacked, top)
            if top in tied:
                continue
            if top in trained or top.removeprefix(TARGET_PREFIX) in trained:
                if top not in trained:  # a target copy: all its leaves, laid out as its block's
                    self._add_block(top, leaves, trainable=False, device=device)
                    continue
                state = [(k, v) for k, v in leaves if not isinstance(v, nn.Parameter)]
                if len(state) + sum(map(_trained, (v for _, v in leaves))) < len(leaves):
                    raise NotImplementedError(f"{top}: a block mixing trained and other tensors")
                self._add_block(top, [(k, v) for k, v in leaves if _trained(v)],
                                trainable=True, device=device)
                self._add_state(top, state, device)
                continue
            for key, v in leaves:
                self.constants[(top, *key)] = v.detach().to(device)
        for name in self.blocks:
            online = name.removeprefix(TARGET_PREFIX)
            if name != online and [(s.key, s.shape) for s in self.specs[name]] != [
                    (s.key, s.shape) for s in self.specs[online]]:
                raise ValueError(f"{name}: not laid out as {online}")

    def _add_block(self, top: str, leaves: list[tuple[tuple[str, ...], torch.Tensor]],
                   trainable: bool, device: torch.device) -> None:
        specs, offset = [], 0
        for key, v in leaves:
            specs.append(Leaf(key, tuple(v.shape[1:]), offset))
            offset += specs[-1].numel
        width = -(-offset // MEMBER_BLOCK) * MEMBER_BLOCK  # each row: whole MEMBER_BLOCKs
        flat = torch.zeros(self.k, width)
        flat[:, :offset] = torch.cat([v.detach().reshape(self.k, -1) for _, v in leaves], 1)
        self.specs[top] = specs
        self.blocks[top] = nn.Parameter(flat.to(device), requires_grad=trainable)

    def _add_state(self, top: str, leaves: list[tuple[tuple[str, ...], torch.Tensor]],
                   device: torch.device) -> None:
        """Block ``top``'s buffers as ``[K, S]`` rows, one per dtype (not padded)."""
        for dtype in dict.fromkeys(v.dtype for _, v in leaves):
            group = [(k, v) for k, v in leaves if v.dtype == dtype]
            specs, offset = [], 0
            for key, v in group:
                specs.append(Leaf(key, tuple(v.shape[1:]), offset))
                offset += specs[-1].numel
            name = f"{top}__{str(dtype).removeprefix('torch.')}"
            self.state_specs[name] = (top, specs)
            rows = torch.cat([v.detach().reshape(self.k, -1) for _, v in group], 1)
            self.state.register_buffer(name, rows.to(device).clone())

    def state_copy(self) -> dict[str, torch.Tensor]:
        """A copy of each state row block (what :meth:`params` lets a forward write into)."""
        return {n: t.clone() for n, t in self.state.named_buffers()}

    @torch.no_grad()
    def commit_state(self, state: dict[str, torch.Tensor], mask: torch.Tensor) -> None:
        """The rows of ``state`` (a :meth:`state_copy`, written by a forward) kept for
        the members in ``mask`` ([K] bool); the others' rows stay as they were."""
        for name, row in self.state.named_buffers():
            row.copy_(torch.where(mask.view(-1, 1), state[name], row))

    def targets(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(online, target) flat pairs: each ``target_<block>`` with its block."""
        return [(self.blocks[n.removeprefix(TARGET_PREFIX)], self.blocks[n])
                for n in self.blocks if n.startswith(TARGET_PREFIX)]

    def views(self, name: str, flat: torch.Tensor | None = None
              ) -> list[tuple[tuple[str, ...], torch.Tensor]]:
        """Block ``name``'s leaves as ``[K, *shape]`` views of its flat row (or of ``flat``,
        laid out the same: a gradient, a saved row)."""
        flat = self.blocks[name] if flat is None else flat
        return [((name, *s.key), flat[:, s.offset:s.offset + s.numel].view(-1, *s.shape))
                for s in self.specs[name]]

    def params(self, state: dict[str, torch.Tensor] | None = None) -> TensorDictBase:
        """The stacked TensorDict the loss reads (batch ``[K]``, the loss's nesting): its
        blocks' leaves views of the flat rows, the blocks' buffers views of the state rows
        (of ``state``, a :meth:`state_copy`, when given), then the constants."""
        td = self.skeleton.empty(recurse=True)
        for name in self.blocks:
            for key, view in self.views(name):
                td.set(key, view)
        for name, (top, specs) in self.state_specs.items():
            rows = getattr(self.state, name) if state is None else state[name]
            for s in specs:
                td.set((top, *s.key), rows[:, s.offset:s.offset + s.numel].view(-1, *s.shape))
        for name in self.tied:
            online = name.removeprefix(TARGET_PREFIX)
            for key, view in self.views(online, self.blocks[online].detach()):
                td.set((name, *key[1:]), view)
        for key, value in self.constants.items():
            td.set(key, value)
        return td

    def block_td(self, name: str) -> TensorDictBase:
        """Block ``name`` alone as the TensorDict of its module (e.g. the actor's params,
        for ``to_module`` on the loss's actor network), nesting as in the loss."""
        td = self.skeleton.get(name).empty(recurse=True)
        for key, view in self.views(name):
            td.set(key[1:], view)
        return td
