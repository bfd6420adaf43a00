"""``memberwise``: a member's element-wise results do not depend on how many others share
its tensor — on the CPU's own vector width, whatever the per-member size."""

from __future__ import annotations

import pytest
import torch
from torch.nn import functional as F

from harness.training.ensemble import MEMBER_BLOCK, memberwise

FUNCTIONS = {"tanh": torch.tanh, "softplus": F.softplus, "sigmoid": torch.sigmoid,
             "exp": torch.exp, "log": torch.log, "pow": lambda t: 0.999 ** t}
SIZES = list(range(1, 40)) + [48, 63, 64, 65, 96, 127, 130]


def _inputs(k: int, n: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(7 * n + k)
    return torch.rand(k, n, generator=g) * 4 + 0.05  # positive: log is defined


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_each_member_gets_what_it_gets_alone_bitwise(name: str) -> None:
    fn = FUNCTIONS[name]
    for n in SIZES:
        for k in (2, 3, 5):
            x = _inputs(k, n).requires_grad_()
            together = memberwise(fn, x)
            together.sum().backward()
            for m in range(k):
                one = x.detach()[m:m + 1].clone().requires_grad_()
                alone = memberwise(fn, one)
                alone.sum().backward()
                assert torch.equal(together[m:m + 1], alone), (name, n, k, m)
                assert torch.equal(x.grad[m:m + 1], one.grad), (name, n, k, m)


def test_shapes_are_kept_and_whole_blocks_pass_through() -> None:
    x = _inputs(3, 2 * 6 * 8).view(3, 2, 8, 6)[:, :, :, :4]  # a non-contiguous view
    out = memberwise(torch.tanh, x)
    assert out.shape == x.shape and torch.equal(out, torch.tanh(x.contiguous()))
    whole = _inputs(2, MEMBER_BLOCK)
    assert torch.equal(memberwise(torch.exp, whole), torch.exp(whole))


@pytest.mark.skipif(torch.backends.cpu.get_cpu_capability() == "DEFAULT",
                    reason="default kernels have no separate vectorised body")
def test_the_sizes_tested_do_reach_the_kernels_scalar_tail() -> None:
    # The control: without memberwise, softplus on member-first rows is not K-independent
    # at these sizes on this CPU, so the test above can fail for the bug it names.
    differs = 0
    for n in SIZES:
        x = _inputs(3, n)
        differs += sum(not torch.equal(F.softplus(x)[m], F.softplus(x[m:m + 1])[0])
                       for m in range(3))
    assert differs > 0
