"""The opt-in torch.compile path: same losses, gradients and updates as eager, and a one-line error without g++."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import pytest
import torch
from torch import Tensor, nn

from teamgail.algos import compile as compile_mod
from teamgail.algos import train_iteration
from teamgail.algos.ppo import PPOConfig
from teamgail.algos.step import PopulationStep, stack_members
from teamgail.data.collect import collect_demonstrations
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_run
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig, resolve

# Every compiled loss in one small run: PPO, reconstruction (λ1) and online BC (λ2).
TINY = TrainConfig(
    env="pcp-5x5",
    method="ours",
    num_envs=4,
    model=ModelConfig(hidden=8, critic_hidden=8),
    ppo=PPOConfig(rollout_steps=64, segment_length=2, segments_per_minibatch=4, epochs=1),
    imitation=ImitationConfig(demo_steps=200, bc="online", bc_weight=0.3, bc_segments=4, disc_lr=1e-3),
)


def _one_iteration(compile: bool) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
    cfg = resolve(dataclasses.replace(TINY, compile=compile))
    demos = collect_demonstrations(cfg.env, cfg.imitation.demo_steps, 0)
    learner, imitation = build_run(cfg, demos)
    assert imitation is not None
    stats = train_iteration(learner, **imitation.hooks())
    params = {f"policy.{k}": v.detach().clone() for k, v in learner.policy.state_dict().items()}
    params.update({f"critic.{k}": v.detach().clone() for k, v in learner.critic.state_dict().items()})
    # The discriminator's steps are compiled too (DiscriminatorProgram): its weights and Adam moments.
    params.update({f"disc.{k}": v.detach().clone() for k, v in imitation.trainer.disc.state_dict().items()})
    opt = imitation.trainer.optimizer
    assert opt is not None
    for i, state in enumerate(opt.state_dict()["state"].values()):
        params.update({f"disc_adam.{i}.{k}": v.detach().clone() for k, v in state.items()})
    return stats, params


def test_compiled_update_matches_eager() -> None:
    eager_stats, eager_params = _one_iteration(compile=False)
    comp_stats, comp_params = _one_iteration(compile=True)
    keys = ("policy_loss", "value_loss", "entropy", "approx_kl", "rec_loss", "bc_loss", "grad_norm", "disc_loss")
    for key in (*keys, "disc_acc_expert", "disc_acc_policy", "disc_logit_expert", "disc_logit_policy", "disc_steps"):
        assert comp_stats[key] == pytest.approx(eager_stats[key], rel=1e-4, abs=1e-6), key
    assert eager_params and eager_params.keys() == comp_params.keys()
    for name, p in eager_params.items():
        torch.testing.assert_close(comp_params[name], p, rtol=1e-4, atol=1e-5, msg=name)


def test_compile_without_a_cpp_compiler_is_one_sentence(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(compile_mod.shutil, "which", lambda name: None)
    with pytest.raises(TeamGailError, match="C\\+\\+ compiler"):
        compile_mod.maybe_compile(lambda x: x, enabled=True)
    f = compile_mod.maybe_compile(len, enabled=False)
    assert f is len  # off: the function itself, no compiler needed


def test_the_cpu_program_gets_the_cpp_wrapper_where_python_headers_exist(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[object] = []
    monkeypatch.setattr(compile_mod, "check_compiler", lambda: None)
    monkeypatch.setattr(compile_mod.torch, "compile", lambda fn, dynamic, options: seen.append((dynamic, options)))

    def fn(x: Tensor) -> Tensor:
        return x

    compile_mod.maybe_compile(fn, enabled=True)
    compile_mod.maybe_compile(fn, enabled=True, device="cuda:0")
    monkeypatch.setattr(compile_mod.sysconfig, "get_paths", lambda: {"include": "/nonexistent"})
    compile_mod.maybe_compile(fn, enabled=True)  # no Python.h to build the C++ wrapper's extension with
    tensors_only = {"guard_filter_fn": torch.compiler.keep_tensor_guards_unsafe}  # every program's guards
    assert seen == [(False, {**tensors_only, "cpp_wrapper": True}), (False, tensors_only), (False, tensors_only)]


class _Linear(nn.Module):
    """(MSE loss, stats) of one linear layer: the smallest module a population step can compile."""

    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(3, 2)

    def forward(self, x: Tensor, y: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        loss = (self.lin(x) - y).pow(2).mean()
        return loss, {"loss": loss.detach()}


@pytest.mark.parametrize("headers", [True, False], ids=["cpp-wrapper", "python-wrapper"])
def test_a_compiled_step_equals_the_eager_one_with_either_wrapper(
    monkeypatch: pytest.MonkeyPatch, headers: bool
) -> None:
    if not compile_mod.has_compiler() or (headers and not compile_mod.has_python_headers()):
        pytest.skip("needs a C++ compiler (and Python's headers for the C++ wrapper)")
    if not headers:
        monkeypatch.setattr(compile_mod, "has_python_headers", lambda: False)
    torch._dynamo.reset()  # a fresh program for each wrapper
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(8, 3, generator=g), torch.randn(8, 2, generator=g)
    models = [_Linear(), _Linear()]
    models[1].load_state_dict(models[0].state_dict())
    start = models[0].lin.weight.detach().clone()
    opts = [torch.optim.Adam(m.parameters(), lr=0.1) for m in models]
    steps = [PopulationStep([m], [o], 1.0, compile=c) for m, o, c in zip(models, opts, (True, False))]
    for _ in range(3):
        for step in steps:
            step.begin()
            step(*stack_members([(x, y)]))
            step.end()
    for p, q in zip(models[0].parameters(), models[1].parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
    assert not torch.equal(models[0].lin.weight, start)  # it did step


def test_each_compiled_function_gets_a_code_object_of_its_own() -> None:
    """Compiled programs are kept per code object and guard only their tensors: two closures of one function must
    not share (and so silently reuse) one another's program."""

    def make(w: float) -> Callable[[Tensor], Tensor]:
        def f(x: Tensor) -> Tensor:
            return x * w

        return f

    if not compile_mod.has_compiler():
        pytest.skip("no C++ compiler")
    a, b = compile_mod.maybe_compile(make(2.0), True), compile_mod.maybe_compile(make(3.0), True)
    x = torch.ones(2)
    assert torch.equal(a(x), x * 2) and torch.equal(b(x), x * 3)
