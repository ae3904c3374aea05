"""studies/bc_fit.py: teacher-forced accuracy on a run's demos, env actions and K-means messages told apart."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from teamgail.algos.ppo import PPOConfig
from teamgail.envs.comm import VOCAB
from teamgail.experiment import run as run_mod
from teamgail.experiment.build import run_demos
from teamgail.experiment.config import ImitationConfig, TrainConfig
from teamgail.experiment.replay import load_run_policy

torch.set_num_threads(1)

TINY = TrainConfig(
    env="pp-5x5",
    method="comm-lfd",
    iterations=1,
    num_envs=8,
    eval_every=1,
    eval_episodes=2,
    ppo=PPOConfig(rollout_steps=64, epochs=1),
    imitation=ImitationConfig(demo_steps=200),
)


@pytest.fixture(scope="module")
def comm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("bcfit") / "comm-lfd"
    run_mod.train(TINY, run_dir=run_dir)
    return run_dir


def test_env_actions_and_messages_are_scored_apart(comm_run: Path, study_script, monkeypatch) -> None:
    mod = study_script("bc_fit")
    policy, cfg = load_run_policy(comm_run)
    demos = run_demos(cfg, run_mod.demonstrations(cfg, comm_run))
    real = policy.unroll
    n_env = policy.spec.classes[0].n_actions // VOCAB
    demo_actions: list[torch.Tensor] = []

    def right_message_wrong_move(obs, h0, starts):  # type: ignore[no-untyped-def]
        out = real(obs, h0, starts)
        demo = demo_actions.pop(0)
        wrong = ((demo // VOCAB + 1) % n_env) * VOCAB + demo % VOCAB  # every move wrong, every symbol right
        return out._replace(logits=torch.nn.functional.one_hot(wrong, out.logits.shape[-1]).float())

    make_sampler = mod.segment_sampler

    def recording_sampler(*args, **kwargs):  # type: ignore[no-untyped-def]
        sampler = make_sampler(*args, **kwargs)
        sample = sampler.sample

        def recording_sample():  # type: ignore[no-untyped-def]
            seg = sample()
            demo_actions.append(seg.actions)
            return seg

        sampler.sample = recording_sample
        return sampler

    monkeypatch.setattr(mod, "segment_sampler", recording_sampler)
    monkeypatch.setattr(policy, "unroll", right_message_wrong_move)
    acc = mod.fit(policy, demos, discrete=True, batches=2)
    assert torch.equal(acc["env"], torch.zeros(3)) and torch.equal(acc["message"], torch.ones(3))


def test_the_real_policy_scores_between_zero_and_one_per_agent(comm_run: Path, study_script) -> None:
    mod = study_script("bc_fit")
    policy, cfg = load_run_policy(comm_run)
    acc = mod.fit(policy, run_demos(cfg, run_mod.demonstrations(cfg, comm_run)), discrete=True, batches=2)
    assert set(acc) == {"env", "message"}
    for v in acc.values():
        assert v.shape == (3,) and bool(((v >= 0) & (v <= 1)).all())
    assert mod.by_class(policy, acc["env"]).startswith("predator ")


def test_a_run_without_its_checkpoint_is_a_row_not_a_crash(
    comm_run: Path, tmp_path: Path, study_script, monkeypatch, capsys
) -> None:
    mod = study_script("bc_fit")
    elsewhere = tmp_path / "trained-elsewhere"
    elsewhere.mkdir()
    (elsewhere / "config.json").write_text((comm_run / "config.json").read_text())
    monkeypatch.setattr("sys.argv", ["bc_fit.py", str(elsewhere), str(comm_run), "--batches", "1"])
    mod.main()
    rows = capsys.readouterr().out.splitlines()[2:]
    assert len(rows) == 2 and "not scored" in rows[0] and "checkpoint.pt does not exist" in rows[0]
    assert rows[1].startswith(f"| {comm_run} | discrete | predator ")
