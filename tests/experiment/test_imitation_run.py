"""Imitation runs (ours, nocomm-lfd, control): presets, demos, BC switches, exact resume, the CLI end to end."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from teamgail.algos.ppo import PPOConfig
from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import save_demonstrations
from teamgail.errors import TeamGailError
from teamgail.experiment import run as run_mod
from teamgail.experiment.build import build_env, build_policy
from teamgail.experiment.config import ImitationConfig, TrainConfig, from_dict, resolve, to_dict

torch.set_num_threads(1)

OURS = TrainConfig(
    env="pcp-5x5",
    method="ours",
    iterations=4,
    num_envs=16,
    eval_every=2,
    eval_episodes=10,
    checkpoint_every=2,
    ppo=PPOConfig(rollout_steps=256, epochs=1),
    imitation=ImitationConfig(demo_steps=400, bc="online", bc_weight=0.3, disc_lr=1e-3),
)


def _values(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if not k.startswith(run_mod.TIMING_PREFIX)} for r in rows]


def test_methods_resolve_to_the_thesis_settings() -> None:
    easy = resolve(TrainConfig(env="pp-5x5", method="ours")).imitation
    assert (easy.discriminator, easy.disc_lr, easy.reconstruction, easy.bc, easy.bc_weight) == (
        "mixed",
        1e-5,
        0.1,
        "none",
        0,
    )
    medium = resolve(TrainConfig(env="pcp-10x10", method="ours"))
    im = medium.imitation
    assert (im.reconstruction, im.bc, im.bc_segments, medium.model.comm) == (0.01, "online", 32, "attention")
    assert im.bc_weight == pytest.approx(10**-0.5) and medium.online_bc_weight == pytest.approx(10**-0.5)
    central = resolve(TrainConfig(method="ours", imitation=ImitationConfig(discriminator="central")))
    assert central.imitation.disc_lr == 1e-3
    nocomm = resolve(TrainConfig(env="fc-10x10", method="nocomm-lfd"))
    assert (nocomm.model.comm, nocomm.imitation.discriminator, nocomm.imitation.reconstruction) == ("none", "local", 0)
    assert nocomm.imitation.bc == "online"  # the thesis gives every method BC on medium/hard (§5.2)
    control = resolve(TrainConfig(env="pcp-10x10", method="control", seed=3))
    assert (control.imitation.bc, control.online_bc_weight, control.uses_demos) == ("none", 0.0, False)
    assert resolve(TrainConfig(method="ours", seed=3)).imitation.demo_seed == 3
    pretrain = resolve(TrainConfig(env="pcp-10x10", method="ours", imitation=ImitationConfig(bc="pretrain")))
    assert pretrain.online_bc_weight == 0.0
    cfg = resolve(OURS)
    assert from_dict(TrainConfig, json.loads(json.dumps(to_dict(cfg)))) == cfg


@pytest.mark.parametrize(
    ("method", "channel"),
    [("rl", "discrete"), ("comm-lfd", "discrete"), ("ours", "differentiable"), ("nocomm-lfd", "differentiable")],
)
def test_comm_channel_defaults_to_the_methods(method: str, channel: str) -> None:
    """The baselines talk through the env's comm action unless told otherwise (thesis §5.2, DESIGN.md)."""
    assert resolve(TrainConfig(method=method)).comm_channel == channel  # type: ignore[arg-type]
    if method == "rl":  # rl may still take the differentiable channel
        assert resolve(TrainConfig(method="rl", comm_channel="differentiable")).comm_channel == "differentiable"


@pytest.mark.parametrize(
    ("cfg", "needle"),
    [
        (TrainConfig(method="ours", model=dataclasses.replace(TrainConfig().model, comm="none")), "nocomm-lfd"),
        (TrainConfig(method="nocomm-lfd", model=dataclasses.replace(TrainConfig().model, comm="concat")), "no comm"),
        (TrainConfig(method="control", demos="x.h5"), "no demonstrations"),
        (TrainConfig(method="control", imitation=ImitationConfig(discriminator="local")), "untrained mixed"),
        (TrainConfig(method="ours", imitation=ImitationConfig(disc_lr=0.0)), "disc_lr"),
        (TrainConfig(method="ours", imitation=ImitationConfig(bc_weight=-1.0)), "bc_weight"),
        (TrainConfig(method="ours", comm_channel="discrete"), "only available with method 'rl'"),
        (TrainConfig(method="comm-lfd", comm_channel="differentiable"), "only through the discrete channel"),
        (TrainConfig(method="rl", imitation=ImitationConfig(absorbing=True)), "method 'rl' uses the env's reward"),
        (TrainConfig(method="ours", imitation=ImitationConfig(grad_penalty=-1.0)), "grad_penalty"),
        (TrainConfig(method="ours", imitation=ImitationConfig(grad_penalty=float("nan"))), "grad_penalty"),
        (TrainConfig(method="control", imitation=ImitationConfig(grad_penalty=10.0)), "method 'control' trains none"),
        (TrainConfig(method="rl", imitation=ImitationConfig(grad_penalty=10.0)), "method 'rl' trains none"),
        (TrainConfig(method="control", imitation=ImitationConfig(disc_history=2)), "method 'control' trains none"),
        (TrainConfig(method="ours", imitation=ImitationConfig(disc_history=0)), "disc_history must be a positive"),
        (TrainConfig(method="ours", imitation=ImitationConfig(disc_replay=0)), "disc_replay"),
        (TrainConfig(method="control", imitation=ImitationConfig(disc_replay=4)), "method 'control' trains none"),
        (
            TrainConfig(method="ours", ppo=PPOConfig(gamma=1.0), imitation=ImitationConfig(absorbing=True)),
            "gamma < 1",
        ),
    ],
)
def test_impossible_imitation_configs(cfg: TrainConfig, needle: str) -> None:
    with pytest.raises(TeamGailError, match=needle):
        resolve(cfg)


def test_resume_after_crash_equals_uninterrupted_for_ours(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, killed_at: Callable[[int], Any]
) -> None:
    full = run_mod.train(OURS, run_dir=tmp_path / "full")
    with killed_at(4):  # after the checkpoint at iteration 2 and one more row
        run_mod.train(OURS, run_dir=tmp_path / "crash")

    def no_collect(*a, **kw):  # type: ignore[no-untyped-def]
        raise AssertionError("a resumed run must reuse its cached demonstrations")

    monkeypatch.setattr("teamgail.data.collect.collect_demonstrations", no_collect)
    resumed = run_mod.resume(tmp_path / "crash")
    a = _values(run_mod.MetricsFile.read(tmp_path / "full" / "metrics.csv"))
    b = _values(run_mod.MetricsFile.read(tmp_path / "crash" / "metrics.csv"))
    assert a == b
    assert {"disc_loss", "rec_loss", "bc_loss", "imitation_reward"} <= set(a[0])
    assert resumed["final_eval_mean_steps"] == full["final_eval_mean_steps"]
    assert [p.name for p in (tmp_path / "crash").glob("demos-*.h5")] == ["demos-pcp-5x5-400-seed0.h5"]


def test_absorbing_run_with_penalty_replay_history_lr_decay_and_agent_reward_std_resumes_exactly_and_old_configs_load(
    tmp_path: Path, killed_at: Callable[[int], Any]
) -> None:
    # The penalty's interpolation weights come from the checkpointed discriminator-data generator, the
    # replayed rollouts and the history's tail from the checkpoint itself, the decayed rate from the
    # iteration count (the checkpoint's optimiser state carries the config's rate, not the last one set),
    # each agent's reward statistics from the checkpointed normaliser.
    im = dataclasses.replace(
        OURS.imitation, absorbing=True, bc="none", grad_penalty=10.0, disc_replay=2, disc_history=3
    )
    ppo = dataclasses.replace(OURS.ppo, lr_schedule="linear", reward_std="per-agent")
    cfg = dataclasses.replace(OURS, env="pp-5x5", iterations=3, imitation=im, ppo=ppo)
    full = run_mod.train(cfg, run_dir=tmp_path / "full")
    with killed_at(3):
        run_mod.train(cfg, run_dir=tmp_path / "crash")
    run_mod.resume(tmp_path / "crash")
    a = _values(run_mod.MetricsFile.read(tmp_path / "full" / "metrics.csv"))
    assert a == _values(run_mod.MetricsFile.read(tmp_path / "crash" / "metrics.csv"))
    assert {"absorbing_logit", "absorbing_share_policy", "absorbing_share_expert", "disc_grad_penalty"} <= set(a[0])
    assert 0 < float(a[0]["absorbing_share_expert"]) < 0.2 and full["iterations"] == 3
    assert [float(r["lr"]) for r in a] == pytest.approx([ppo.lr, ppo.lr * 2 / 3, ppo.lr / 3])
    # config.json files written before the switches existed have none of their keys: they mean off.
    data = to_dict(resolve(OURS))
    del data["imitation"]["absorbing"], data["imitation"]["grad_penalty"], data["imitation"]["disc_replay"]
    del data["imitation"]["disc_history"], data["ppo"]["lr_schedule"], data["ppo"]["reward_std"]
    old = from_dict(TrainConfig, data)
    assert old.imitation.absorbing is False and old.imitation.grad_penalty == 0.0 and old.imitation.disc_replay == 1
    assert old.ppo.lr_schedule == "constant" and old.imitation.disc_history == 1 and old.ppo.reward_std == "pooled"


def test_pretrain_changes_the_policy_before_iteration_one(tmp_path: Path) -> None:
    cfg = resolve(OURS)  # the policy a run starts from: seeded from cfg.seed alone
    fresh = build_policy(cfg, build_env(cfg, 1, cfg.seed), torch.Generator().manual_seed(cfg.seed)).state_dict()
    cfgs = {
        m: resolve(dataclasses.replace(OURS, imitation=ImitationConfig(demo_steps=400, bc=m)))
        for m in ("none", "pretrain")
    }
    nothing, imitation = run_mod.setup_run(cfgs["none"], tmp_path)
    assert imitation is not None and imitation.bc is None and imitation.hooks()["extra_loss"] is not None  # λ1 only
    assert all(torch.equal(v, nothing.policy.state_dict()[k]) for k, v in fresh.items())
    pretrained, imitation = run_mod.setup_run(cfgs["pretrain"], tmp_path)
    assert pretrained.iteration == 0 and imitation is not None and imitation.bc_weight == 0.0
    assert any(not torch.equal(v, pretrained.policy.state_dict()[k]) for k, v in fresh.items())
    losses = json.loads((tmp_path / "pretrain.json").read_text())["bc_loss_per_epoch"]
    assert len(losses) == 10 and losses[-1] < losses[0]


def test_pretrain_lr_sets_the_pretraining_rate_apart_from_the_online_one(tmp_path: Path) -> None:
    def pretrained(ppo_lr: float, pretrain_lr: float | None, where: str) -> dict[str, torch.Tensor]:
        im = ImitationConfig(demo_steps=400, bc="pretrain", pretrain_epochs=2, pretrain_lr=pretrain_lr)
        cfg = resolve(dataclasses.replace(OURS, ppo=dataclasses.replace(OURS.ppo, lr=ppo_lr), imitation=im))
        (tmp_path / where).mkdir()
        learner, _ = run_mod.setup_run(cfg, tmp_path / where)
        assert learner.optimizer.param_groups[0]["lr"] == ppo_lr  # the online rate is untouched
        return learner.policy.state_dict()

    thesis = pretrained(1e-3, None, "a")  # default: pretraining at ppo.lr
    split = pretrained(1e-4, 1e-3, "b")
    slow = pretrained(1e-4, None, "c")
    assert all(torch.equal(v, split[k]) for k, v in thesis.items())
    assert any(not torch.equal(v, slow[k]) for k, v in thesis.items())
    with pytest.raises(TeamGailError, match=r"imitation\.pretrain_lr"):
        resolve(dataclasses.replace(OURS, imitation=ImitationConfig(bc="pretrain", pretrain_lr=0.0)))


def test_demos_file_is_validated_before_the_run_starts(tmp_path: Path) -> None:
    other = save_demonstrations(tmp_path / "pp.h5", collect_demonstrations("pp-5x5", 50, seed=0, num_envs=4))
    with pytest.raises(TeamGailError, match="not 'pcp-5x5'"):
        run_mod.train(dataclasses.replace(OURS, demos=str(other)), run_dir=tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
    good = save_demonstrations(tmp_path / "pcp.h5", collect_demonstrations("pcp-5x5", 300, seed=1, num_envs=4))
    cfg = dataclasses.replace(OURS, demos=str(good), iterations=1)
    run_mod.train(cfg, run_dir=tmp_path / "good")
    assert not list((tmp_path / "good").glob("demos-*.h5"))  # the given file is used, nothing is generated


@pytest.mark.parametrize("method", ["nocomm-lfd", "control"])
def test_baseline_methods_run(tmp_path: Path, method: str) -> None:
    cfg = dataclasses.replace(OURS, method=method, iterations=2, imitation=ImitationConfig(demo_steps=300))
    summary = run_mod.train(cfg, run_dir=tmp_path / method)
    rows = run_mod.MetricsFile.read(tmp_path / method / "metrics.csv")
    # control is ours with an untrained discriminator, so it keeps the reconstruction loss.
    assert summary["iterations"] == 2 and ("rec_loss" in rows[0]) == (method == "control")
    if method == "control":
        assert float(rows[-1]["disc_steps"]) == 0.0 and not list((tmp_path / method).glob("demos-*.h5"))
    else:
        assert float(rows[-1]["disc_steps"]) == 2.0


def test_cli_trains_ours_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    args = ["train", "--env", "pcp-5x5", "--method", "ours", "--iterations", "2", "--num-envs", "16"]
    args += ["--ppo.rollout-steps", "256", "--eval-every", "2", "--eval-episodes", "5"]
    args += ["--imitation.demo-steps", "300", "--out", str(out), "--no-progress"]
    proc = subprocess.run([sys.executable, "-m", "teamgail.cli", *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout[proc.stdout.index("{") :])
    assert summary["method"] == "ours" and summary["iterations"] == 2 and summary["env_steps"] == 512
    saved = json.loads((out / "config.json").read_text())
    assert saved["imitation"]["discriminator"] == "mixed" and saved["imitation"]["reconstruction"] == 0.1
    assert (out / "checkpoint.pt").is_file() and (out / "demos-pcp-5x5-300-seed0.h5").is_file()
    # A bad --demos file is one error line and exit 2 (in-process: a second interpreter start costs seconds).
    from teamgail import cli

    with pytest.raises(SystemExit) as exit_info:
        cli.main([*args[:-3], "--demos", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "x"), "--no-progress"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "Traceback" not in err and "does not exist" in err
    assert not (tmp_path / "x").exists()
