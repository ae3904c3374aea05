"""Reverse (reconstruction) models: own message never an input, padded logits, learnability, end-to-end gradients."""

from __future__ import annotations

import pytest
import torch

from teamgail.errors import TeamGailError
from teamgail.nn import MASK_FILL, TeamPolicy
from teamgail.nn.reverse import ReverseAttention, ReverseMLP, make_reverse, reconstruction_loss
from teamgail.spaces import TeamSpec

MODES = ("concat", "attention")
M = 6


def _logits(spec: TeamSpec, lead: tuple[int, ...], gen: torch.Generator, fill: float = MASK_FILL) -> torch.Tensor:
    """Random logits [*lead, N, A_max] padded like the policy's (``fill`` beyond each agent's action count)."""
    a_max = int(spec.n_actions.max())
    x = torch.randn(*lead, spec.n_agents, a_max, generator=gen) * 2
    pad = torch.arange(a_max)[None, :] >= torch.as_tensor(spec.n_actions)[:, None]
    return x.masked_fill(pad, fill)


@pytest.mark.parametrize("mode", MODES)
def test_shape_and_classes(mode: str, spec: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(0)
    model = make_reverse(mode, spec, M, hidden=16, generator=gen)
    assert isinstance(model, ReverseMLP if mode == "concat" else ReverseAttention)
    for lead in [(5,), (3, 4)]:
        out = model(_logits(spec, lead, gen), torch.randn(*lead, spec.n_agents, M, generator=gen))
        assert out.shape == (*lead, spec.n_agents, M) and torch.isfinite(out).all()


@pytest.mark.parametrize("mode", MODES)
def test_own_message_is_never_an_input(mode: str, hetero: TeamSpec) -> None:
    """d m̂_i / d m_i is exactly 0; d m̂_i / d m_j (j ≠ i) and d m̂_i / d logits are not."""
    gen = torch.Generator().manual_seed(1)
    model = make_reverse(mode, hetero, M, hidden=16, generator=gen)
    logits = _logits(hetero, (4,), gen).requires_grad_()
    messages = torch.randn(4, hetero.n_agents, M, generator=gen, requires_grad=True)
    pred = model(logits, messages)
    for i in range(hetero.n_agents):
        g_m, g_l = torch.autograd.grad(pred[:, i].sum(), (messages, logits), retain_graph=True)
        assert torch.count_nonzero(g_m[:, i]) == 0, i
        for j in range(hetero.n_agents):
            if j != i:
                assert g_m[:, j].abs().max() > 0, (i, j)
            assert g_l[:, j].abs().max() > 0, (i, j)  # every agent's action distribution is an input
        assert torch.isfinite(g_l).all()


@pytest.mark.parametrize("mode", MODES)
def test_own_message_value_does_not_change_own_prediction(mode: str, hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(2)
    model = make_reverse(mode, hetero, M, hidden=16, generator=gen)
    logits = _logits(hetero, (5,), gen)
    messages = torch.randn(5, hetero.n_agents, M, generator=gen)
    base = model(logits, messages)
    for i in range(hetero.n_agents):
        moved = messages.clone()
        moved[:, i] += 10.0
        out = model(logits, moved)
        torch.testing.assert_close(out[:, i], base[:, i], atol=1e-6, rtol=0)
        others = [j for j in range(hetero.n_agents) if j != i]
        assert (out[:, others] - base[:, others]).abs().max() > 1e-4


@pytest.mark.parametrize("mode", MODES)
def test_padded_logits_are_ignored_and_finite(mode: str, hetero: TeamSpec) -> None:
    """The padded entries' value (MASK_FILL or any other large negative) changes nothing; no NaN in grads."""
    gen = torch.Generator().manual_seed(3)
    model = make_reverse(mode, hetero, M, hidden=16, generator=gen)
    logits = _logits(hetero, (6,), gen).requires_grad_()
    messages = torch.randn(6, hetero.n_agents, M, generator=gen, requires_grad=True)
    loss = reconstruction_loss(model, logits, messages)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(logits.grad).all() and torch.isfinite(messages.grad).all()
    other_fill = logits.detach().masked_fill(logits.detach() <= MASK_FILL, -1e4)
    torch.testing.assert_close(model(other_fill, messages), model(logits, messages))


@pytest.mark.parametrize("mode", MODES)
def test_logit_offset_carries_no_information(mode: str, hetero: TeamSpec) -> None:
    """Only the action distribution is an input: shifting an agent's valid logits by a constant changes nothing."""
    gen = torch.Generator().manual_seed(4)
    model = make_reverse(mode, hetero, M, hidden=16, generator=gen)
    logits = _logits(hetero, (5,), gen)
    messages = torch.randn(5, hetero.n_agents, M, generator=gen)
    shifted = torch.where(logits > MASK_FILL / 2, logits + 7.0, logits)
    torch.testing.assert_close(model(shifted, messages), model(logits, messages), atol=1e-5, rtol=1e-5)


def test_loss_is_mean_squared_error_over_message_dims(hetero: TeamSpec) -> None:
    gen = torch.Generator().manual_seed(5)
    model = make_reverse("concat", hetero, M, hidden=8, generator=gen)
    logits, messages = _logits(hetero, (3, 2), gen), torch.randn(3, 2, hetero.n_agents, M, generator=gen)
    pred = model(logits, messages)
    naive = torch.stack(
        [((pred[..., i, :] - messages[..., i, :]) ** 2).sum(-1).mean() / M for i in range(hetero.n_agents)]
    ).mean()
    torch.testing.assert_close(reconstruction_loss(model, logits, messages), naive)


def test_targets_are_not_detached_by_default(hetero: TeamSpec) -> None:
    """End to end (§4.3): the loss reaches m_i through its target as well as through the other agents' inputs."""
    gen = torch.Generator().manual_seed(6)
    model = make_reverse("concat", hetero, M, hidden=8, generator=gen)
    logits = _logits(hetero, (4,), gen)
    messages = torch.randn(4, hetero.n_agents, M, generator=gen, requires_grad=True)
    (g_full,) = torch.autograd.grad(reconstruction_loss(model, logits, messages), messages)
    (g_det,) = torch.autograd.grad(reconstruction_loss(model, logits, messages, detach_targets=True), messages)
    pred = model(logits, messages).detach()
    # The difference is exactly the target path: d/dm_i of mean (m̂ - m)² with m̂ held fixed.
    target_path = -2 * (pred - messages.detach()) / pred.numel()
    torch.testing.assert_close(g_full - g_det, target_path)


@pytest.mark.parametrize("mode", MODES)
def test_reconstruction_is_learnable(mode: str, hetero: TeamSpec) -> None:
    """A toy where m_i is a fixed function of agent i's action distribution: L_R falls well below its start."""
    gen = torch.Generator().manual_seed(7)
    model = make_reverse(mode, hetero, M, hidden=32, generator=gen)
    logits = _logits(hetero, (256,), gen)
    mix = torch.randn(int(hetero.n_actions.max()), M, generator=gen)
    probs = torch.softmax(logits, -1)
    messages = torch.tanh(3 * (probs - probs.mean(-1, keepdim=True)) @ mix)  # [B, N, M]
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    with torch.no_grad():
        start = reconstruction_loss(model, logits, messages).item()
    for _ in range(150):
        loss = reconstruction_loss(model, logits, messages, detach_targets=True)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.2 * start, (start, loss.item())


@pytest.mark.parametrize("mode", MODES)
def test_gradient_reaches_the_policy(mode: str, hetero: TeamSpec, random_obs) -> None:  # type: ignore[no-untyped-def]
    gen = torch.Generator().manual_seed(8)
    policy = TeamPolicy(hetero, hidden=16, comm=mode, message_dim=M, generator=gen)
    model = make_reverse(mode, hetero, M, hidden=16, generator=gen)
    out = policy.unroll(random_obs(hetero, (3, 2), gen), policy.initial_state(2), torch.zeros(3, 2, dtype=torch.bool))
    reconstruction_loss(model, out.logits, out.messages).backward()
    for name, p in policy.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert all(p.grad is not None and p.grad.abs().max() > 0 for p in model.parameters())


def test_make_reverse_rejects_modes_without_messages(hetero: TeamSpec) -> None:
    with pytest.raises(TeamGailError, match="concat"):
        make_reverse("none", hetero, M)
