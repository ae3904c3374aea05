"""On an accelerator (``--device cuda``): the same runs as on the CPU to float rounding, single and as a population,
with CPU checkpoints. Marked ``cuda`` and skipped where torch sees no GPU; `bench/device_check.sh` runs them."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from teamgail.algos.ppo import PPOConfig
from teamgail.experiment import population as pop
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs an accelerator (torch sees no GPU)"),
]

# Every part of an iteration: mixed discriminator, reconstruction (λ1), online BC (λ2), GAE, evaluations.
TINY = TrainConfig(
    env="pcp-5x5",
    method="ours",
    iterations=2,
    num_envs=8,
    eval_every=2,
    eval_episodes=4,
    checkpoint_every=1,
    model=ModelConfig(hidden=8, critic_hidden=8),
    ppo=PPOConfig(rollout_steps=128, segment_length=4, segments_per_minibatch=8, epochs=2),
    imitation=ImitationConfig(demo_steps=200, bc="online", bc_weight=0.3, bc_segments=4, disc_lr=1e-3),
)


def _close_runs(a: Path, b: Path) -> None:
    """Two runs' logged numbers and final weights agree to float rounding (GPU kernels round differently)."""
    ra, rb = run_mod.MetricsFile.read(a / "metrics.csv"), run_mod.MetricsFile.read(b / "metrics.csv")
    assert ra and len(ra) == len(rb)
    for x, y in zip(ra, rb):
        for k in ("policy_loss", "value_loss", "disc_loss", "rec_loss", "bc_loss", "mean_episode_length"):
            assert float(x[k]) == pytest.approx(float(y[k]), rel=1e-3, abs=1e-4), k
    pa = torch.load(a / "checkpoint.pt", weights_only=True)
    pb = torch.load(b / "checkpoint.pt", weights_only=True)
    for part in ("policy", "critic"):
        for name, value in pa[part].items():
            assert value.device.type == "cpu", "checkpoints hold CPU tensors whatever device trained"
            torch.testing.assert_close(value, pb[part][name], rtol=1e-3, atol=1e-4, msg=f"{part}.{name}")


@pytest.mark.parametrize("compile", [False, True])
def test_a_run_on_the_accelerator_equals_the_cpu_run(tmp_path: Path, compile: bool) -> None:
    run_mod.train(TINY, run_dir=tmp_path / "cpu")
    run_mod.train(dataclasses.replace(TINY, device="cuda", compile=compile), run_dir=tmp_path / "cuda")
    _close_runs(tmp_path / "cpu", tmp_path / "cuda")
    assert json.loads((tmp_path / "cuda" / "provenance.json").read_text())["device"] == "cuda"


def test_auto_picks_the_accelerator_and_a_cuda_run_resumes_on_the_cpu(tmp_path: Path) -> None:
    one = dataclasses.replace(TINY, iterations=1, device="auto")
    run_mod.train(one, run_dir=tmp_path / "run")
    assert json.loads((tmp_path / "run" / "provenance.json").read_text())["device"] == "cuda"
    run_mod.resume(tmp_path / "run", iterations=2, device="cpu")
    run_mod.train(TINY, run_dir=tmp_path / "cpu")
    _close_runs(tmp_path / "cpu", tmp_path / "run")


def test_a_population_on_the_accelerator_equals_its_members_single_runs(tmp_path: Path) -> None:
    cuda = dataclasses.replace(TINY, device="cuda")
    pop.train_population([dataclasses.replace(cuda, seed=s) for s in (0, 1)], tmp_path / "pop")
    for s in (0, 1):
        run_mod.train(dataclasses.replace(TINY, seed=s), run_dir=tmp_path / f"single-{s}")
        _close_runs(tmp_path / f"single-{s}", tmp_path / "pop" / f"seed-{s}")
