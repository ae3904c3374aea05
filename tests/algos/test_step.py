"""The population step: each member's update is exactly clip_grad_norm_ + torch.optim.Adam, in its optimiser's state."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import Tensor, nn

from teamgail.algos import step as step_mod
from teamgail.algos.step import PopulationStep, stack_members


@pytest.fixture(params=["autograd", "functional"])
def compiled(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> bool:
    """Both ways a step differentiates: per-member autograd (compile off) and the vmapped functional program that
    ``torch.compile`` compiles (compile on), here run as traced Python without compiling, to keep the test fast."""
    if request.param == "autograd":
        return False
    monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    return True


class _Regression(nn.Module):
    """A two-layer MLP whose forward is (MSE loss, stats) on (x, y): the population step's module contract."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 2))

    def forward(self, x: Tensor, y: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        loss = (self.net(x) - y).pow(2).mean()
        return loss, {"loss": loss.detach(), "_out": self.net(x).detach()}


def _data(seed: int) -> tuple[Tensor, Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(16, 4, generator=g) * 3, torch.randn(16, 2, generator=g) * 3


def _reference(model: _Regression, opt: torch.optim.Adam, max_norm: float, x: Tensor, y: Tensor) -> float:
    loss, _ = model(x, y)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    norm = nn.utils.clip_grad_norm_(model.parameters(), max_norm)
    opt.step()
    return float(norm)


def _assert_same(ours: nn.Module, opt: torch.optim.Adam, ref: nn.Module, ref_opt: torch.optim.Adam) -> None:
    for (name, p), q in zip(ours.named_parameters(), ref.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=name)
        for key in ("exp_avg", "exp_avg_sq", "step"):
            torch.testing.assert_close(opt.state[p][key], ref_opt.state[q][key], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("max_norm", [100.0, 0.05])  # the clip inactive, and active on every step
def test_each_member_steps_as_clip_grad_norm_and_torch_adam_with_its_own_rate(max_norm: float, compiled: bool) -> None:
    torch.manual_seed(0)
    models = [_Regression() for _ in range(3)]
    refs = [copy.deepcopy(m) for m in models]
    rates = [3e-2, 1e-2, 0.0]
    opts = [torch.optim.Adam(m.parameters(), lr=lr, eps=1e-5) for m, lr in zip(models, rates)]
    ref_opts = [torch.optim.Adam(m.parameters(), lr=lr, eps=1e-5) for m, lr in zip(refs, rates)]
    step = PopulationStep(models, opts, max_norm, compile=compiled)
    for i in range(4):
        data = [_data(10 * i + k) for k in range(3)]
        step.begin()
        stats = step(*stack_members(data))
        step.end()
        for k in range(3):
            want_norm = _reference(refs[k], ref_opts[k], max_norm, *data[k])
            assert float(stats["grad_norm"][k]) == pytest.approx(want_norm, rel=1e-5)
        assert stats["_out"].shape == (3, 16, 2)  # non-scalar stats come back per member
    for k in range(3):
        _assert_same(models[k], opts[k], refs[k], ref_opts[k])
    # Each optimiser's state_dict is torch's own: it loads into a fresh torch Adam.
    torch.optim.Adam(refs[0].parameters(), lr=3e-2, eps=1e-5).load_state_dict(opts[0].state_dict())


def test_an_inactive_member_keeps_its_parameters_and_state(compiled: bool) -> None:
    models = [_Regression() for _ in range(2)]
    opts = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in models]
    step = PopulationStep(models, opts, 5.0, compile=compiled)
    before = [p.detach().clone() for p in models[1].parameters()]
    step.begin()
    step(*stack_members([_data(0), _data(1)]), active=torch.tensor([True, False]))
    step.end()
    assert all(torch.equal(p, q) for p, q in zip(models[1].parameters(), before))
    assert float(opts[1].state[next(models[1].parameters())].get("step", 0.0)) == 0.0
    assert float(opts[0].state[next(models[0].parameters())]["step"]) == 1.0


def test_a_changed_rate_takes_effect_without_rebuilding(compiled: bool) -> None:
    model = _Regression()
    opt = torch.optim.Adam(model.parameters(), lr=0.0)
    step = PopulationStep([model], [opt], 5.0, compile=compiled)
    before = [p.detach().clone() for p in model.parameters()]
    for lr in (0.0, 1e-2):
        opt.param_groups[0]["lr"] = lr
        step.begin()
        step(*stack_members([_data(0)]))
        step.end()
        assert all(torch.equal(p, q) for p, q in zip(model.parameters(), before)) == (lr == 0.0)


def test_parameters_outside_the_module_are_left_alone_and_mismatches_refused(compiled: bool) -> None:
    model, other = _Regression(), nn.Linear(3, 3)
    opt = torch.optim.Adam([*model.parameters(), *other.parameters()], lr=1e-2)
    step = PopulationStep([model], [opt], 5.0, compile=compiled)
    before = other.weight.detach().clone()
    step.begin()
    step(*stack_members([_data(0)]))
    step.end()
    assert torch.equal(other.weight, before) and not opt.state[other.weight]  # as Adam treats a grad of None
    with pytest.raises(ValueError, match="holding parameters of its module"):
        PopulationStep([model], [torch.optim.Adam(other.parameters())], 5.0)
    with pytest.raises(ValueError, match="plain Adam"):
        PopulationStep([model], [torch.optim.Adam(model.parameters(), weight_decay=0.1)], 5.0)
    wider = nn.Module()
    wider.net = nn.Sequential(nn.Linear(4, 9), nn.Tanh(), nn.Linear(9, 2))
    with pytest.raises(ValueError, match="same parameter names and shapes"):
        PopulationStep([model, wider], [opt, torch.optim.Adam(wider.parameters())], 5.0)


def test_saturated_inputs_give_finite_updates(compiled: bool) -> None:
    model = _Regression()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    step = PopulationStep([model], [opt], 5.0, compile=compiled)
    x, y = _data(0)
    step.begin()
    stats = step(*stack_members([(x * 1e6, y * 1e6)]))  # huge gradients: the clip bounds the step, no NaN
    step.end()
    assert torch.isfinite(stats["grad_norm"]).all()
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_steps_with_one_share_key_run_one_program_and_others_their_own(compiled: bool) -> None:
    def build(share: object) -> PopulationStep:
        model = _Regression()
        opt = torch.optim.Adam(model.parameters(), lr=1e-2)
        return PopulationStep([model], [opt], 1.0, compile=compiled, share=share)

    a, b, c = (build(("regression", compiled, k)) for k in (1, 1, 2))
    assert a._update is b._update  # compiled once for both (torch.compile would recompile per closure)
    assert c._update is not a._update and build(None)._update is not build(None)._update
    model = _Regression()
    meta = PopulationStep(
        [model],
        [torch.optim.Adam(model.parameters(), lr=1e-2)],
        1.0,
        compile=compiled,
        device="meta",
        share=("regression", compiled, 1),
    )
    assert meta._update is not a._update  # one program per device: its template's buffers live there
    # The shared program steps each member on its own parameters: b moves, a stays where it was.
    before = [p.detach().clone() for p in a.modules[0].parameters()]
    x, y = _data(0)
    b.begin()
    b(*stack_members([(x, y)]))
    b.end()
    assert all(torch.equal(p, q) for p, q in zip(a.modules[0].parameters(), before))
    assert not all(torch.equal(p, q) for p, q in zip(b.modules[0].parameters(), before))


def test_a_functional_step_refuses_a_batch_of_another_structure(monkeypatch: pytest.MonkeyPatch) -> None:
    """Its compiled program checks only tensor shapes (``maybe_compile``): a None where a tensor was, or another
    Python number, must not reach it."""
    monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    model = _Regression()
    step = PopulationStep([model], [torch.optim.Adam(model.parameters(), lr=1e-2)], 5.0, compile=True)
    x, y = stack_members([_data(0)])
    step.begin()
    step(x, y)
    for other in ((x, None), (x, y, 1.0)):
        with pytest.raises(ValueError, match="another structure"):
            step(*other)
    step(x, y)  # the structure it was built for still runs
    step.end()
