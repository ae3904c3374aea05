"""``attend``: nn.MultiheadAttention's output and head-averaged weights, from the module's own weights."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from teamgail.nn.attention import attend


def _module(embed: int, kdim: int, seed: int, bias: bool = True) -> nn.MultiheadAttention:
    torch.manual_seed(seed)
    attn = nn.MultiheadAttention(embed, 2, bias=bias, kdim=kdim, vdim=kdim, batch_first=True)
    with torch.no_grad():
        for p in attn.parameters():  # non-zero biases, so a dropped bias fails
            p.normal_(0.0, 0.5)
    return attn


@pytest.mark.parametrize(("kdim", "bias"), [(8, True), (5, True), (8, False)])  # packed or separate q/k/v weights
def test_equals_the_module_with_and_without_an_additive_mask(kdim: int, bias: bool) -> None:
    attn = _module(8, kdim, 0, bias)
    q, kv = torch.randn(7, 4, 8), torch.randn(7, 4, kdim)
    mask = (torch.rand(7 * 2, 4, 4) < 0.4).float() * -1e9  # [B·heads, Nq, Nk], as AttentionComm builds it
    mask[:, torch.arange(4), torch.arange(4)] = 0.0
    for m in (None, mask, mask[0]):
        want, want_w = attn(q, kv, kv, attn_mask=m, need_weights=True)
        got, got_w = attend(attn, q, kv, kv, m)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(got_w, want_w, rtol=1e-5, atol=1e-6)


def test_equals_the_module_with_a_boolean_mask_and_passes_the_same_gradient() -> None:
    attn = _module(6, 6, 1)
    q, tokens = torch.randn(5, 3, 6, requires_grad=True), torch.randn(5, 6, 6)
    mask = torch.zeros(3, 6, dtype=torch.bool)
    mask[torch.arange(3), 3 + torch.arange(3)] = True  # ReverseAttention's: query i may not see token 3 + i
    want, _ = attn(q, tokens, tokens, attn_mask=mask)
    (g_want,) = torch.autograd.grad(want.square().sum(), q)
    got, _ = attend(attn, q, tokens, tokens, mask)
    (g_got,) = torch.autograd.grad(got.square().sum(), q)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(g_got, g_want, rtol=1e-4, atol=1e-5)


def test_refuses_what_it_does_not_implement() -> None:
    with pytest.raises(ValueError, match="without dropout"):
        attend(nn.MultiheadAttention(4, 2, dropout=0.1, batch_first=True), *[torch.randn(2, 3, 4)] * 3)
    for module in (
        nn.MultiheadAttention(4, 2),  # sequence-first
        nn.MultiheadAttention(4, 2, add_bias_kv=True, batch_first=True),
        nn.MultiheadAttention(4, 2, add_zero_attn=True, batch_first=True),
    ):
        with pytest.raises(ValueError, match="batch-first"):
            attend(module, *[torch.randn(2, 3, 4)] * 3)
    fine = nn.MultiheadAttention(4, 2, batch_first=True)
    assert attend(fine, *[torch.randn(2, 3, 4)] * 3)[0].shape == (2, 3, 4)
