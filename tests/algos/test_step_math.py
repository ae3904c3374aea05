"""The population step's written-out clip and Adam on stacked [K, P] rows against torch's own, member by member.

``clip_and_adam`` must equal ``nn.utils.clip_grad_norm_`` (over every gradient, frozen parameters
included) followed by ``torch.optim.Adam`` at each member's own rate, skip inactive members without
touching their state, and count Adam's steps per member; the whole step must do so with a frozen
part of the module.
"""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from teamgail.algos import step as step_mod
from teamgail.algos.step import PopulationStep, clip_and_adam, member_slice, stack_members

SHAPES = [(4, 3), (3,), (2,)]
"""Three parameters; the last is frozen (its gradient counts in the norm, it is never updated)."""
BETAS, EPS, MAX_NORM = (0.8, 0.95), 1e-3, 1.0
"""Unusual betas and a large ε, so swapping β1/β2 or moving ε inside the root changes the numbers."""


def _grads(gen: torch.Generator, scales: list[float]) -> torch.Tensor:
    """[K, P] gradients, one row per member (the parameters of SHAPES flattened and joined); member k's scaled by
    ``scales[k]`` (some under the clip, some over)."""
    s = torch.tensor(scales)
    return torch.randn(len(scales), P, generator=gen) * s[:, None]


P = sum(torch.Size(shape).numel() for shape in SHAPES)
HELD = torch.cat([torch.full((torch.Size(shape).numel(),), i < 2) for i, shape in enumerate(SHAPES)])
"""[P]: the entries of the two held parameters (the third is frozen)."""


def _split(row: torch.Tensor) -> list[torch.Tensor]:
    """A member's row [P] as the parameters of SHAPES."""
    return [x.view(shape) for x, shape in zip(row.split([torch.Size(s).numel() for s in SHAPES]), SHAPES)]


def test_clip_and_adam_equals_clip_grad_norm_and_torch_adam_per_member() -> None:
    gen = torch.Generator().manual_seed(0)
    k_members, rates = 3, torch.tensor([1e-2, 3e-2, 5e-3])
    start = torch.randn(k_members, P, generator=gen)
    params = start.clone()
    state = (torch.zeros(k_members, P), torch.zeros(k_members, P), torch.zeros(k_members))
    refs = [[nn.Parameter(p.clone()) for p in _split(start[k])] for k in range(k_members)]
    ref_opts = [torch.optim.Adam(r[:2], lr=float(rates[k]), betas=BETAS, eps=EPS) for k, r in enumerate(refs)]
    hyper = {"betas": BETAS, "eps": EPS, "max_grad_norm": MAX_NORM}
    masks = [[True, True, True], [True, False, True], [False, True, True], [True, True, False]]
    for active in masks:
        grads = _grads(gen, [0.05, 3.0, 0.3])  # member 1's norm is over the clip, the others under it
        norms = clip_and_adam(params, grads, state, rates, torch.tensor(active), HELD, hyper)
        for k in range(k_members):
            want = torch.linalg.vector_norm(grads[k])
            assert float(norms[k]) == pytest.approx(float(want), rel=1e-5)
            if not active[k]:
                continue
            for p, g in zip(refs[k], _split(grads[k])):
                p.grad = g.clone()
            assert float(nn.utils.clip_grad_norm_(refs[k], MAX_NORM)) == pytest.approx(float(want), rel=1e-5)
            ref_opts[k].step()
    for k in range(k_members):
        n_steps = sum(m[k] for m in masks)
        mine = zip(_split(params[k]), _split(state[0][k]), _split(state[1][k]))
        for i, (p, m, v) in enumerate(mine):
            if i == 2:  # the frozen parameter: never moved, no Adam state in torch's optimiser
                assert torch.equal(p, _split(start[k])[2]) and not ref_opts[k].state.get(refs[k][2])
                continue
            torch.testing.assert_close(p, refs[k][i].detach(), rtol=1e-5, atol=1e-7)
            ref_state = ref_opts[k].state[refs[k][i]]
            torch.testing.assert_close(m, ref_state["exp_avg"], rtol=1e-5, atol=1e-8)
            torch.testing.assert_close(v, ref_state["exp_avg_sq"], rtol=1e-5, atol=1e-10)
        assert float(state[2][k]) == float(ref_opts[k].state[refs[k][0]]["step"]) == n_steps


def test_an_all_inactive_step_changes_nothing() -> None:
    gen = torch.Generator().manual_seed(1)
    params = torch.randn(2, P, generator=gen)
    state = (torch.rand(2, P, generator=gen), torch.rand(2, P, generator=gen), torch.full((2,), 4.0))
    before = copy.deepcopy((params, state))
    hyper = {"betas": BETAS, "eps": EPS, "max_grad_norm": MAX_NORM}
    clip_and_adam(
        params, _grads(gen, [1.0, 1.0]), state, torch.tensor([0.1, 0.1]), torch.zeros(2, dtype=torch.bool), HELD, hyper
    )
    assert torch.equal(params, before[0])
    assert all(torch.equal(a, b) for a, b in zip(state, before[1]))


class _TwoLayers(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Linear(4, 6)
        self.head = nn.Linear(6, 2)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        loss = (self.head(torch.tanh(self.body(x))) - y).pow(2).mean()
        return loss, {"loss": loss.detach()}


@pytest.mark.parametrize("compiled", [False, True])
def test_a_frozen_part_counts_in_the_clip_but_is_never_updated(compiled: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    if compiled:
        monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    torch.manual_seed(2)
    models = [_TwoLayers() for _ in range(2)]
    refs = copy.deepcopy(models)
    rates = [2e-2, 5e-3]
    opts = [torch.optim.Adam(m.head.parameters(), lr=lr, betas=BETAS, eps=EPS) for m, lr in zip(models, rates)]
    ref_opts = [torch.optim.Adam(m.head.parameters(), lr=lr, betas=BETAS, eps=EPS) for m, lr in zip(refs, rates)]
    step = PopulationStep(models, opts, 0.3, compile=compiled)
    frozen = [m.body.weight.detach().clone() for m in models]
    gen = torch.Generator().manual_seed(3)
    for active in ([True, True], [False, True], [True, True]):
        data = [(torch.randn(8, 4, generator=gen) * 3, torch.randn(8, 2, generator=gen)) for _ in models]
        step.begin()
        stats = step(*stack_members(data), active=torch.tensor(active))
        step.end()
        for k, (ref, opt) in enumerate(zip(refs, ref_opts)):
            if not active[k]:
                continue
            ref.zero_grad()  # the frozen body's gradient too (the optimiser holds only the head)
            ref(*data[k])[0].backward()
            norm = nn.utils.clip_grad_norm_(ref.parameters(), 0.3)  # the body's gradient is in the norm
            opt.step()
            assert float(stats["grad_norm"][k]) == pytest.approx(float(norm), rel=1e-5)
            assert float(member_slice(stats, k)["loss"]) == pytest.approx(float(stats["loss"][k]))
    for m, ref, f in zip(models, refs, frozen):
        assert torch.equal(m.body.weight, f)
        for p, q in zip(m.head.parameters(), ref.head.parameters()):
            torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-7)
    for opt, ref_opt, m, ref in zip(opts, ref_opts, models, refs):
        for p, q in zip(m.head.parameters(), ref.head.parameters()):
            assert float(opt.state[p]["step"]) == float(ref_opt.state[q]["step"])
            torch.testing.assert_close(
                opt.state[p]["exp_avg_sq"], ref_opt.state[q]["exp_avg_sq"], rtol=1e-5, atol=1e-10
            )


@pytest.mark.parametrize("compiled", [False, True])
def test_identical_members_take_identical_steps(compiled: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    if compiled:
        monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    torch.manual_seed(4)
    first = _TwoLayers()
    models = [first, copy.deepcopy(first)]
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in models]
    step = PopulationStep(models, opts, 1.0, compile=compiled)
    x, y = torch.randn(8, 4), torch.randn(8, 2)
    for _ in range(2):
        step.begin()
        stats = step(*stack_members([(x, y), (x, y)]))
        step.end()
        assert torch.equal(stats["grad_norm"][0], stats["grad_norm"][1])
    assert all(torch.equal(p, q) for p, q in zip(*(m.parameters() for m in models)))


def test_a_step_needs_begin_and_end_needs_a_begin() -> None:
    model = _TwoLayers()
    step = PopulationStep([model], [torch.optim.Adam(model.parameters())], 1.0)
    batch = stack_members([(torch.randn(2, 4), torch.randn(2, 2))])
    with pytest.raises(AssertionError, match="begin"):
        step(*batch)
    step.begin()
    step(*batch)
    step.end()
    with pytest.raises(AssertionError, match="begin"):
        step(*batch)  # end() closed it
    with pytest.raises(AssertionError, match="begin"):
        step.end()


def test_the_clip_coefficient_is_max_over_norm_plus_1e6_as_torchs() -> None:
    """At tiny norms the 1e-6 in max / (norm + 1e-6) dominates: the clipped gradient must still be torch's."""
    g = torch.full((1, 4), 1e-6)  # norm 2e-6
    p, ref = torch.zeros(1, 4), nn.Parameter(torch.zeros(4))
    state = (torch.zeros(1, 4), torch.zeros(1, 4), torch.zeros(1))
    hyper = {"betas": BETAS, "eps": EPS, "max_grad_norm": 1e-6}
    held = torch.ones(4, dtype=torch.bool)
    clip_and_adam(p, g, state, torch.tensor([1.0]), torch.ones(1, dtype=torch.bool), held, hyper)
    ref.grad = g[0].clone()
    nn.utils.clip_grad_norm_([ref], 1e-6)
    torch.testing.assert_close(state[0][0], (1 - BETAS[0]) * ref.grad, rtol=1e-6, atol=0)


def test_the_eager_step_ignores_stale_gradients_and_leaves_none() -> None:
    torch.manual_seed(5)
    model = _TwoLayers()
    ref = copy.deepcopy(model)
    opt, ref_opt = torch.optim.Adam(model.parameters(), lr=1e-2), torch.optim.Adam(ref.parameters(), lr=1e-2)
    for p in model.parameters():
        p.grad = torch.full_like(p, 7.0)  # e.g. left by an earlier backward outside the step
    step = PopulationStep([model], [opt], 1.0)
    x, y = torch.randn(8, 4), torch.randn(8, 2)
    step.begin()
    step(*stack_members([(x, y)]))
    step.end()
    assert all(p.grad is None for p in model.parameters())
    ref(x, y)[0].backward()
    nn.utils.clip_grad_norm_(ref.parameters(), 1.0)
    ref_opt.step()
    for p, q in zip(model.parameters(), ref.parameters()):
        torch.testing.assert_close(p, q)
