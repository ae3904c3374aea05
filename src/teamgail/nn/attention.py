"""Multi-head attention over a team's few agents, written as plain matmuls on an ``nn.MultiheadAttention``'s weights.

``nn.MultiheadAttention`` hands the product to ``scaled_dot_product_attention``, which on a CPU picks a
flash-attention kernel tiled for long sequences. Over a team the sequences are 3–20 tokens long and
the batch is thousands of team-steps: in a bfloat16 medium iteration that kernel took more than a
third of the time (``bench/profile_kernels.py``, docs/performance.md), and it has no
``vmap`` batching rule, so a population step falls back to a loop over its members. Three small
batched matmuls and a softmax compute the same attention, which ``torch.compile`` fuses with what
is around it. The module stays the parameter container, so checkpoints and initialisation are
unchanged.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _projections(attn: nn.MultiheadAttention) -> tuple[Tensor, Tensor, Tensor]:
    """The query, key and value projection weights [E, E], [E, kdim], [E, vdim] of either parameter layout."""
    if attn.in_proj_weight is not None:  # kdim = vdim = embed_dim: one packed [3E, E] weight
        w_q, w_k, w_v = attn.in_proj_weight.chunk(3)
        return w_q, w_k, w_v
    assert attn.q_proj_weight is not None and attn.k_proj_weight is not None and attn.v_proj_weight is not None
    return attn.q_proj_weight, attn.k_proj_weight, attn.v_proj_weight


def attend(
    attn: nn.MultiheadAttention, query: Tensor, key: Tensor, value: Tensor, mask: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """``attn(query, key, value, attn_mask=mask)`` of a batch-first module without dropout, and its weights.

    query [B, Nq, E], key [B, Nk, kdim], value [B, Nk, vdim]; ``mask`` bool [Nq, Nk] (True: may not attend)
    or additive float [Nq, Nk] or [B·heads, Nq, Nk] (``nn.MultiheadAttention``'s layouts). Returns the
    output [B, Nq, E] and the attention weights averaged over the heads [B, Nq, Nk].
    """
    if not attn.batch_first or attn.dropout != 0.0 or attn.bias_k is not None or attn.add_zero_attn:
        raise ValueError("attend() implements a batch-first nn.MultiheadAttention without dropout or extra keys.")
    b, nq, e = query.shape
    nk, heads = key.shape[1], attn.num_heads
    d = e // heads
    w_q, w_k, w_v = _projections(attn)
    b_q, b_k, b_v = (None, None, None) if attn.in_proj_bias is None else attn.in_proj_bias.chunk(3)
    # [B, N, E] -> [B, heads, N, d]: head h holds the features h·d .. (h+1)·d - 1, as the module splits them.
    q = F.linear(query, w_q, b_q).view(b, nq, heads, d).transpose(1, 2)
    k = F.linear(key, w_k, b_k).view(b, nk, heads, d).transpose(1, 2)
    v = F.linear(value, w_v, b_v).view(b, nk, heads, d).transpose(1, 2)
    scores = q @ k.transpose(-2, -1) / math.sqrt(d)  # [B, heads, Nq, Nk]
    if mask is not None:
        if mask.dtype == torch.bool:
            scores = scores.masked_fill(mask, float("-inf"))
        else:
            scores = scores + (mask if mask.dim() == 2 else mask.view(b, heads, nq, nk))
    weights = torch.softmax(scores, dim=-1)
    out = (weights @ v).transpose(1, 2).reshape(b, nq, e)  # heads joined back in feature order
    return attn.out_proj(out), weights.mean(dim=1)
