"""``teamgail eval``'s line: steps per episode and success beside the env's own return, for the team and each agent."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from teamgail.algos.ppo import PPOConfig
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.replay import evaluate_run, evaluation_summary

TINY = TrainConfig(env="pcp-5x5", iterations=1, num_envs=16, eval_episodes=4, ppo=PPOConfig(rollout_steps=256))


def test_the_line_holds_the_team_return_and_every_agents(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from teamgail.cli import main

    run_mod.train(TINY, run_dir=tmp_path / "r")
    line = evaluation_summary(tmp_path / "r", episodes=20, seed=5)
    stats = evaluate_run(tmp_path / "r", episodes=20, seed=5)
    assert f"{stats.mean:.3f} ± {stats.std:.3f} steps per episode" in line
    agents = dict(re.findall(r"(\w+_\d) (-?\d+\.\d+)", line))
    assert list(agents) == ["predator_0", "predator_1", "capture_0"]
    assert [float(v) for v in agents.values()] == pytest.approx(stats.agent_returns.tolist(), abs=1e-3)
    team = float(re.search(r"return (-?\d+\.\d+) ±", line).group(1))  # type: ignore[union-attr]
    assert team == pytest.approx(sum(stats.agent_returns), abs=2e-3)  # the team's is the agents' sum
    main(["eval", str(tmp_path / "r"), "--episodes", "20", "--seed", "5"])
    assert line in capsys.readouterr().out
