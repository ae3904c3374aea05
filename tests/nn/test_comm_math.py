"""The communication modules against agent-by-agent references (thesis §4.1): concat and attention."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from teamgail.errors import TeamGailError
from teamgail.nn.comm import AttentionComm, ConcatComm, NoComm, make_comm


def _randn(*shape: int, seed: int) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed))


def test_concat_is_own_state_then_the_others_messages_in_canonical_order() -> None:
    n, hidden, m_dim = 4, 3, 2
    comm = ConcatComm(n, hidden, m_dim)
    h, m = _randn(2, 5, n, hidden, seed=0), _randn(2, 5, n, m_dim, seed=1)
    z = comm(h, m)
    assert comm.out_dim == hidden + (n - 1) * m_dim == z.shape[-1]
    for i in range(n):
        want = torch.cat([h[..., i, :], *[m[..., j, :] for j in range(n) if j != i]], dim=-1)
        assert torch.equal(z[..., i, :], want)


def test_none_passes_the_own_state() -> None:
    h = _randn(3, 2, 4, seed=2)
    assert torch.equal(NoComm(4)(h, _randn(3, 2, 5, seed=3)), h) and NoComm(4).out_dim == 4


def _randomised(comm: AttentionComm, seed: int) -> AttentionComm:
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in comm.parameters():  # biases and the LayerNorm's affine too (they start at 0 and 1)
            p.copy_(torch.randn(p.shape, generator=gen) * 0.5)
    return comm


def _reference(
    comm: AttentionComm, h: torch.Tensor, m: torch.Tensor, hear: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """z_i = LayerNorm(h_i + ReLU(W_o [head_1; ...] + b_o)), head = Σ_j softmax_j(q_i·k_j/√d) v_j, agent by agent,
    the softmax over the senders i hears (``hear`` [N, N], receiver i, sender j); and the weights [N, N] averaged
    over the heads."""
    attn, heads = comm.attn, comm.attn.num_heads
    hidden = h.shape[-1]
    d = hidden // heads
    if attn._qkv_same_embed_dim:
        w_q, w_k, w_v = attn.in_proj_weight.chunk(3)
    else:
        w_q, w_k, w_v = attn.q_proj_weight, attn.k_proj_weight, attn.v_proj_weight
    b_q, b_k, b_v = attn.in_proj_bias.chunk(3)
    n = h.shape[0]
    keys = [w_k @ m[j] + b_k for j in range(n)]
    values = [w_v @ m[j] + b_v for j in range(n)]
    out, mean_weights = [], []
    for i in range(n):
        q = w_q @ h[i] + b_q
        per_head, head_weights = [], []
        for k in range(heads):
            part = slice(k * d, (k + 1) * d)
            heard = [j for j in range(n) if hear is None or hear[i, j]]
            scores = torch.stack([q[part] @ keys[j][part] / math.sqrt(d) for j in heard])
            weights = torch.softmax(scores, 0)
            per_head.append(sum(w * values[j][part] for w, j in zip(weights, heard)))
            head_weights.append(torch.zeros(n).index_copy(0, torch.tensor(heard), weights))
        a = attn.out_proj.weight @ torch.cat(per_head) + attn.out_proj.bias
        x = h[i] + torch.relu(a)
        out.append(F.layer_norm(x, (hidden,), comm.norm.weight, comm.norm.bias, comm.norm.eps))
        mean_weights.append(torch.stack(head_weights).mean(0))
    return torch.stack(out), torch.stack(mean_weights)


@pytest.mark.parametrize("message_dim", [6, 3])  # m = h (packed projections) and projected messages
def test_attention_equals_the_agent_by_agent_reference(message_dim: int) -> None:
    comm = _randomised(AttentionComm(6, message_dim, heads=2), 4)
    n = 4
    h, m = _randn(2, 3, n, 6, seed=5), _randn(2, 3, n, message_dim, seed=6)
    z = comm(h, m)
    assert z.shape == (2, 3, n, 6) and comm.out_dim == 6
    for b in range(2):
        for t in range(3):
            torch.testing.assert_close(z[b, t], _reference(comm, h[b, t], m[b, t])[0], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("message_dim", [6, 3])
def test_attention_and_its_weights_with_a_hear_mask_equal_the_reference(message_dim: int) -> None:
    comm = _randomised(AttentionComm(6, message_dim, heads=2), 10)
    n = 4
    h, m = _randn(2, 3, n, 6, seed=11), _randn(2, 3, n, message_dim, seed=12)
    hear = _randn(2, 3, n, n, seed=13) > 0.0
    hear[..., torch.arange(n), torch.arange(n)] = True  # everyone hears itself (the channel's rule)
    z, w = comm(h, m, hear), comm.weights(h, m, hear)
    assert w.shape == (2, 3, n, n)
    for b in range(2):
        for t in range(3):
            want_z, want_w = _reference(comm, h[b, t], m[b, t], hear[b, t])
            torch.testing.assert_close(z[b, t], want_z, rtol=1e-4, atol=1e-5)
            torch.testing.assert_close(w[b, t], want_w, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(comm.weights(h, m)[0, 0], _reference(comm, h[0, 0], m[0, 0])[1], rtol=1e-4, atol=1e-5)
    # One leading dimension [B, N, ·] as well as two: the leading shape is restored, whatever its length.
    torch.testing.assert_close(comm(h[0], m[0], hear[0]), z[0])
    torch.testing.assert_close(comm.weights(h[0], m[0], hear[0]), w[0])


def test_attention_routes_each_agents_output_to_that_agent() -> None:
    comm = _randomised(AttentionComm(4, 4, heads=2), 7)
    h, m = _randn(5, 3, 4, seed=8), _randn(5, 3, 4, seed=9)
    z = comm(h, m)
    perm = torch.tensor([2, 0, 1])  # permuting the agents permutes the outputs the same way
    torch.testing.assert_close(comm(h[:, perm], m[:, perm]), z[:, perm], rtol=1e-5, atol=1e-6)
    # Agent i's own state enters its output beyond the attention (the residual).
    h2 = h.clone()
    h2[:, 1] += 1.0
    changed = (comm(h2, m) - z).abs().amax(-1)  # [5, 3]
    assert torch.all(changed[:, 1] > 1e-3)


def test_make_comm_builds_each_mode_and_rejects_others() -> None:
    assert isinstance(make_comm("none", 3, 4, 2), NoComm)
    concat = make_comm("concat", 3, 4, 2)
    assert isinstance(concat, ConcatComm) and concat.out_dim == 4 + 2 * 2
    attention = make_comm("attention", 3, 4, 2)
    assert isinstance(attention, AttentionComm) and attention.attn.num_heads == 2
    assert attention.out_dim == 4 and attention.attn.embed_dim == 4 and attention.attn.kdim == 2
    # The agent table is rebuilt from the team size, never saved in a checkpoint.
    assert "others" not in concat.state_dict() and concat.others.dtype == torch.long
    with pytest.raises(TeamGailError, match="unknown comm mode"):
        make_comm("broadcast", 3, 4, 2)
