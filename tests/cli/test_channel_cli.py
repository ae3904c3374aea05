"""The channel on the command line: bad constraints are one line and exit 2; eval, probe and render use a channel."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import imageio.v3 as iio
import pytest
import torch

from teamgail.algos.ppo import PPOConfig
from teamgail.cli import main
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig
from teamgail.nn.channel import ChannelConfig

torch.set_num_threads(1)


def _error(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert exc.value.code == 2 and len(lines) == 1 and lines[0].startswith("teamgail: error:"), err
    return lines[0]


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--channel.noise", "-0.5"], "channel.noise"),
        (["--channel.drop", "1.5"], "channel.drop"),
        (["--eval-channel.drop", "-0.1"], "eval_channel.drop"),
        (["--channel.bits", "0"], "channel.bits"),
        (["--channel.range", "-1"], "channel.range"),
        (["--channel.delay", "-1"], "channel.delay"),
        (["--method", "nocomm-lfd", "--channel.noise", "0.1"], "sends none"),
        (["--method", "comm-lfd", "--channel.drop", "0.1"], "discrete comm action"),
        (["--method", "rl", "--channel.bits", "2"], "discrete comm action"),
    ],
)
def test_train_refuses_bad_constraints_in_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, flags: list[str], needle: str
) -> None:
    line = _error(capsys, "train", "--env", "pcp-5x5", "--out", str(tmp_path / "run"), *flags)
    assert needle in line
    assert not (tmp_path / "run").exists()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = TrainConfig(
        env="pcp-5x5",
        method="ours",
        iterations=1,
        num_envs=4,
        eval_every=1,
        eval_episodes=2,
        model=ModelConfig(hidden=8, critic_hidden=8),
        ppo=PPOConfig(rollout_steps=32, segment_length=4, segments_per_minibatch=4, epochs=1),
        imitation=ImitationConfig(demo_steps=100, disc_batch=16),
        channel=ChannelConfig(noise=0.2),
    )
    out = tmp_path_factory.mktemp("channel") / "run"
    run_mod.train(dataclasses.replace(cfg), run_dir=out)
    return out


def test_eval_probe_and_render_take_a_channel(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["eval", str(run_dir), "--episodes", "4", "--channel.drop", "0.5", "--channel.delay", "1"])
    assert "channel drop=0.5,delay=1" in capsys.readouterr().out
    plot = run_dir / "probe.png"
    main(["probe", str(run_dir), "--episodes", "12", "--out", str(plot)])
    out = capsys.readouterr().out
    assert "| target |" in out and "| sender |" in out and "R² (shuffled)" in out and plot.stat().st_size > 0
    plain, bars = run_dir / "plain.gif", run_dir / "bars.gif"
    main(["render", str(run_dir), "--out", str(plain)])
    main(["render", str(run_dir), "--out", str(bars), "--messages", "--channel.bits", "1"])
    a, b = iio.imread(plain), iio.imread(bars)
    assert b.shape[1] > a.shape[1] and b.shape[2] == a.shape[2]  # a strip of bars per agent under the grid
    assert "channel.drop" in _error(capsys, "eval", str(run_dir), "--channel.drop", "2")
    assert "channel.range" in _error(capsys, "probe", str(run_dir), "--channel.range", "-2")
