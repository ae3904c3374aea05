"""studies/pretrain_probe.py: every variant starts from the same pretrained state; only updates move the policy."""

from __future__ import annotations

from pathlib import Path

import pytest

from teamgail.algos.ppo import PPOConfig


def test_frozen_and_critic_only_leave_the_pretrained_policy_as_it_was(tmp_path: Path, study_script) -> None:
    mod = study_script("pretrain_probe")
    cfg = mod.probe_config(
        "pp-5x5", 10, iterations=2, num_envs=16, ppo=PPOConfig(rollout_steps=256, epochs=1),
        imitation={"demo_steps": 300, "pretrain_epochs": 1},
    )  # fmt: skip
    result = mod.probe(cfg, tmp_path / "work", list(mod.VARIANTS), iterations=1)
    before = result["pretrained_eval"]["eval_mean_steps"]
    variants = result["variants"]
    assert set(variants) == set(mod.VARIANTS)
    # Same evaluation episodes for all: a policy no update touched scores exactly what it scored before.
    assert variants["frozen"]["eval"]["eval_mean_steps"] == before
    assert variants["critic-only"]["eval"]["eval_mean_steps"] == before
    assert variants["frozen"]["iterations"][0]["approx_kl"] == 0.0
    assert variants["thesis"]["iterations"][0]["approx_kl"] > 0.0
    # shared-adam and fused-pretrain repeat the same pretraining (same seeds, same batches) through
    # another Adam: the same loss up to the kernels' rounding.
    for name in mod.PRETRAINING:
        assert "pretrained_eval" in variants[name]
        assert variants[name]["bc_loss_per_epoch"] == pytest.approx(result["bc_loss_per_epoch"], rel=1e-3)


def test_a_baseline_is_probed_through_its_own_channel(tmp_path: Path, study_script) -> None:
    # comm-lfd clones the K-means-augmented demos (env action × message) through the discrete
    # channel: pretraining and the frozen variant must run on its product actions, not ours'.
    mod = study_script("pretrain_probe")
    cfg = mod.probe_config(
        "pcp-5x5", 10, "comm-lfd", iterations=2, num_envs=16, ppo=PPOConfig(rollout_steps=256, epochs=1),
        imitation={"demo_steps": 300, "pretrain_epochs": 1},
    )  # fmt: skip
    assert cfg.comm_channel == "discrete"
    result = mod.probe(cfg, tmp_path / "work", ["frozen"], iterations=1)
    assert result["method"] == "comm-lfd"
    assert result["variants"]["frozen"]["eval"]["eval_mean_steps"] == result["pretrained_eval"]["eval_mean_steps"]
