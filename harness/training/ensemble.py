"""Stacked networks for a population: K members' MLPs evaluated in one batched matmul.

Every network keeps its parameters in one flat tensor of shape ``[K, P]`` (member first);
each layer's weight and bias are views into it, so one member's parameters are one row,
an optimiser step is a handful of element-wise ops on a few ``[K, P]`` tensors, and a
soft target update is one ``lerp_``. Inputs are laid out member first, ``[K, B, in]``,
and every op keeps members apart: member k's output, loss and gradient depend only on
member k's row (which is what makes a member's curve independent of who else is in its
population, and keeps a diverging member's NaNs out of the others).

Each member's initial weights are drawn from that member's own generator, in a fixed
order, so member k starts from the same weights whatever K is.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from itertools import pairwise

import torch
from torch import nn
from torch.nn import functional as F

# Element-wise kernels run a vectorised body over pairs of whole vectors and a scalar loop
# over the tail, and for transcendental functions the two round differently (softplus and
# sigmoid on AVX2; tanh, exp and log may too on AVX512, whose body strides 32 floats). On a
# member-first tensor a member's values fall in the body for one K and in the tail for
# another, so every parameter block and every :func:`memberwise` block is a whole number
# of MEMBER_BLOCK floats: a multiple of the body's stride on every instruction set torch
# dispatches to, so each member's values take the same path whatever K is.
MEMBER_BLOCK = 64


def memberwise(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """``fn(x)`` for an element-wise ``fn`` on a member-first ``x``, K-independent bitwise.

    Each member's values are laid out in whole blocks of :data:`MEMBER_BLOCK` floats
    (padded with ones, finite under every function used here) before ``fn`` runs, so
    member k's result, and its gradient, are the ones it gets alone. A contiguous ``x``
    whose members already fill whole blocks is passed through untouched. The padding is
    one ``cat`` with a cached block of ones (the values ``F.pad`` wrote, in 1 op, not 8).
    """
    k = x.shape[0]
    n = x.numel() // k if k else 0
    pad = -n % MEMBER_BLOCK
    if pad == 0 and x.is_contiguous():
        return fn(x)
    flat = x.view(k, n) if x.is_contiguous() else x.reshape(k, n)  # reshape: 2 ops
    rows = torch.cat([flat, _ones(k, pad, x.dtype, x.device)], dim=1)
    # The first n of each row: a view (the last dim is contiguous, so splitting it views).
    return fn(rows)[:, :n].view(x.shape)


@functools.cache
def _ones(k: int, n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A ``[k, n]`` block of ones (memberwise's padding); never written to."""
    return torch.ones(k, n, dtype=dtype, device=device)


@functools.cache
def constant(value: float) -> torch.Tensor:
    """``value`` as a 0-dim float32 CPU tensor: as an operand of a float32 op (on any
    device) it is the CPU scalar a Python float becomes, rounded to float32 alike, without
    the wrap and cast (4 aten ops) the Python float costs at every call. Never written to.
    """
    return torch.tensor(value, dtype=torch.float32)


VIEW_CACHE_SIZE = 8
"""Parameter tensors (targets, detached copies) whose layer views a network keeps."""

LAYERNORM_EPS = 1e-5
"""``nn.LayerNorm``'s default ε."""


def layer_norm(h: torch.Tensor, gain: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """LayerNorm of each row of ``h [K·C, B, H]`` over its H units, with per-row-group
    ``gain`` and ``shift`` ``[K·C, 1, H]``: ``nn.LayerNorm(H)`` of member k's own gain and bias.

    ``F.layer_norm`` normalises each length-H row on its own (its mean, variance and
    1/√(var + ε) read that row alone, the same kernel path for any number of rows); the
    affine part is a multiply, then an add (each rounded once: no fused multiply-add that
    a vector body and a scalar tail could round apart). So member k's numbers do not
    depend on K (``tests/test_remedies.py`` checks it bitwise, values and gradients).
    """
    return F.layer_norm(h, h.shape[-1:], eps=LAYERNORM_EPS) * gain + shift


def member_generators(seeds: Sequence[int], device: str | torch.device,
                      salt: int = 0) -> list[torch.Generator]:
    """One seeded ``torch.Generator`` per member (``salt`` separates independent streams)."""
    gens = []
    for seed in seeds:
        g = torch.Generator(device=device)
        g.manual_seed(int(seed) * 1_000_003 + salt)
        gens.append(g)
    return gens


def per_member(gens: Sequence[torch.Generator], active: Sequence[bool], shape: tuple[int, ...],
               device: torch.device | str, kind: str = "normal", high: Sequence[int] = ()
               ) -> torch.Tensor:
    """``[K, *shape]`` draws, member k's from its own generator; inactive members draw nothing.

    ``kind`` is ``normal`` (standard normal floats), ``uniform`` (floats in [-1, 1)) or
    ``index`` (integers in ``[0, high[k])``). Inactive members get zeros and leave their
    generator untouched, so a paused member's random stream is the one it would have alone.
    """
    dtype = torch.long if kind == "index" else torch.float32
    # Member k's row is drawn in place: randn/randint/rand are empty + normal_/random_/
    # uniform_ on a fresh contiguous tensor, so drawing into the (contiguous) row of one
    # [K, ...] tensor gives the same numbers and leaves the generator in the same state,
    # without a stack of K tensors.
    out = torch.empty((len(gens), *shape), dtype=dtype, device=device)
    for k, (g, on) in enumerate(zip(gens, active, strict=True)):
        row = out[k]
        if not on:
            row.zero_()
        elif kind == "index":
            row.random_(0, max(int(high[k]), 1), generator=g)
        elif kind == "uniform":  # rand * 2 - 1, each rounded as the separate ops round
            row.uniform_(0.0, 1.0, generator=g).mul_(constant(2.0)).sub_(constant(1.0))
        else:
            row.normal_(generator=g)
    return out


class EnsembleMLP(nn.Module):
    """K members × C copies of an MLP ``in → hidden → hidden → out`` with ReLUs.

    ``forward(x)`` takes ``[K, B, in]`` (the same input for every copy) or
    ``[K, C, B, in]`` (one input per copy) and returns ``[K, C, B, out]`` (C > 1) or
    ``[K, B, out]`` (C == 1). ``out_act`` is applied to the output (``tanh`` for a
    deterministic actor). ``detach=True`` evaluates with the parameters held fixed (the
    critic inside an actor loss).

    ``norm=True`` puts a LayerNorm after each hidden layer, before its ReLU (Linear →
    LayerNorm → ReLU, as RLPD's critics; ``critic_norm: layernorm``, docs/remedies.md):
    each row normalised over its hidden units (ε = :data:`LAYERNORM_EPS`), then a
    per-member gain and bias (initialised to 1 and 0, as ``nn.LayerNorm``). Gain and bias
    sit in the flat row right after their layer's bias, so Adam, the soft target update
    and checkpoints treat them as any other parameter; the linear layers draw the same
    initial weights as without ``norm``. With ``norm=False`` the layout is the plain MLP's.
    """

    def __init__(self, members: int, in_features: int, out_features: int, hidden: int,
                 gens: Sequence[torch.Generator], copies: int = 1, out_act: str | None = None,
                 device: str | torch.device = "cpu", norm: bool = False) -> None:
        super().__init__()
        if len(gens) != members:
            raise ValueError(f"{members} members need {members} generators, got {len(gens)}")
        self.members, self.copies, self.out_act, self.norm = members, copies, out_act, norm
        self.dims = [in_features, hidden, hidden, out_features]
        hidden_units = sum(self.dims[1:-1])
        used = sum(i * o + o for i, o in pairwise(self.dims)) + (2 * hidden_units if norm else 0)
        # Each copy's block is padded to whole MEMBER_BLOCKs, so every member's row starts
        # and ends on a vector boundary: element-wise kernels (Adam, lerp) then treat a
        # member's elements the same way whatever K is.
        self.per_copy = -(-used // MEMBER_BLOCK) * MEMBER_BLOCK
        self._used = used
        flat = torch.empty(members, copies * self.per_copy)
        for k, g in enumerate(gens):  # member by member: k's weights come from k's stream
            flat[k] = self._init_member(g, flat.device)
        self.flat = nn.Parameter(flat.to(device))
        self._view_cache: dict[tuple, list[tuple[torch.Tensor, ...]]] = {}

    def _init_member(self, g: torch.Generator, device: torch.device) -> torch.Tensor:
        """``nn.Linear``'s default init (uniform ±1/√fan_in) for every copy and layer."""
        cpu = torch.Generator()
        cpu.manual_seed(int(torch.randint(0, 2**62, (1,), generator=g, device=g.device)))
        parts = []
        last = len(self.dims) - 2
        for _ in range(self.copies):
            for n, (i, o) in enumerate(pairwise(self.dims)):
                bound = 1.0 / math.sqrt(i)
                parts.append((torch.rand(i * o + o, generator=cpu) * 2 - 1) * bound)
                if self.norm and n < last:  # LayerNorm gain 1, bias 0 (no draw)
                    parts += [torch.ones(o), torch.zeros(o)]
            parts.append(torch.zeros(self.per_copy - self._used))
        return torch.cat(parts).to(device)

    def _views(self, flat: torch.Tensor, rowwise: bool = False) -> list[tuple[torch.Tensor, ...]]:
        """Per layer ``(weight, bias)``, or ``(weight, bias, gain, shift)`` for a normed
        hidden layer: views of ``flat`` shaped ``[K·C, in, out]`` and ``[K·C, 1, out]``.
        ``rowwise``: a one-unit layer's weight as its row ``[K·C, 1, in]`` (the same memory
        as the transpose of ``[K·C, in, 1]``, one view instead of a view and a transpose).

        One ``split`` of each copy's block (not a slice per view): its backward writes
        every view's gradient into one buffer, where a slice per view zero-filled a
        whole ``[K, P]`` gradient for each (≈ 6 % of a width-256 update). Each element's
        gradient is the same sum, so the numbers are the slices' bit for bit.
        """
        k, c = flat.shape[0], flat.shape[1] // self.per_copy
        # [K, C, P] (one copy: [K, P] as it is, no view and no view backward)
        per, dim = (flat.view(k, c, self.per_copy), 2) if c > 1 else (flat, 1)
        last = len(self.dims) - 2
        shapes = []  # per layer: (rows, out) of each view
        for n, (i, o) in enumerate(pairwise(self.dims)):
            weight = (1, i) if rowwise and n == last and o == 1 else (i, o)
            shapes.append([weight, (1, o)] + ([(1, o), (1, o)] if self.norm and n < last else []))
        sizes = [rows * o for layer in shapes for rows, o in layer]
        chunks = iter(per.split([*sizes, self.per_copy - sum(sizes)], dim=dim))
        # Each chunk [K, (C,) rows·out] has its K and C dims mergeable: a view (1 op).
        return [tuple(next(chunks).view(k * c, rows, o) for rows, o in layer)
                for layer in shapes]

    def _cached_views(self, flat: torch.Tensor) -> list[tuple[torch.Tensor, ...]]:
        """:meth:`_views` (``rowwise``), kept for parameters no gradient flows into (target
        copies, a detached critic, acting under ``no_grad``): views of the same memory stay
        valid as the parameters change in place (Adam, the soft update, a checkpoint's
        restore), so they are built once. Views that carry a gradient are built on every
        call (their autograd node belongs to one graph).
        """
        if flat.requires_grad and torch.is_grad_enabled():
            return self._views(flat, rowwise=True)
        key = (flat.data_ptr(), tuple(flat.shape), tuple(flat.stride()), flat.device)
        views = self._view_cache.get(key)
        if views is None:
            if len(self._view_cache) >= VIEW_CACHE_SIZE:  # the cache keeps its memory alive
                self._view_cache.pop(next(iter(self._view_cache)))
            views = self._view_cache[key] = self._views(flat.detach(), rowwise=True)
        return views

    def layers(self, flat: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``(weight [K·C, in, out], bias [K·C, 1, out])`` views of ``flat`` per layer.

        ``flat`` may hold the first C' < C copies only (``flat[:, :C' * per_copy]``).
        """
        return [(v[0], v[1]) for v in self._views(flat)]

    def norms(self, flat: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``(gain [K·C, 1, hidden], bias [K·C, 1, hidden])`` views of ``flat`` per hidden
        layer's LayerNorm (empty without ``norm``)."""
        return [(v[2], v[3]) for v in self._views(flat) if len(v) == 4]

    def apply_flat(self, flat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """The network with parameters ``flat`` (the live ones, a target copy, detached).

        ``flat`` holding only the first copies (:meth:`first_copy`) evaluates those.
        """
        k, c = flat.shape[0], flat.shape[1] // self.per_copy
        if c > 1 and x.dim() == 3:
            x = x.unsqueeze(1).expand(k, c, *x.shape[1:])
        batch = x.shape[-2]
        shape = (k * c, batch, x.shape[-1])
        if x.shape != shape:  # [K, B, in] with one copy is the shape already
            h = x.view(shape) if x.is_contiguous() else x.reshape(shape)  # reshape: 2 ops
        else:
            h = x
        layers = self._cached_views(flat)
        for n, (w, b, *norm) in enumerate(layers):
            if n == len(layers) - 1 and self.dims[-1] == 1:
                # A one-unit output (a critic's Q or V), its weight the row w [K·C, 1, in]:
                # a row-wise dot product is 2-4× faster than a batched matmul with N = 1,
                # forward and backward.
                h = (h * w).sum(-1, keepdim=True) + b
            else:
                h = torch.baddbmm(b, h, w)
            if norm:
                h = layer_norm(h, *norm)
            if n < len(layers) - 1:
                h = torch.relu(h)
        if self.out_act == "tanh":
            h = memberwise(torch.tanh, h)
        # [K·C, B, out] is [K, B, out] already when C == 1: no view (and no view backward).
        return h.view(k, c, batch, -1) if c > 1 else h

    def first_copy(self, flat: torch.Tensor) -> torch.Tensor:
        """The first copy's parameters of ``flat`` (e.g. TD3's Q_1 alone)."""
        return flat[:, :self.per_copy]

    def forward(self, x: torch.Tensor, detach: bool = False) -> torch.Tensor:
        return self.apply_flat(self.flat.detach() if detach else self.flat, x)
