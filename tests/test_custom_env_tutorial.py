"""docs/custom_env.md end to end: its commands and scripts, run in order on a tiny budget, from demos to a GIF.

The test reads the tutorial itself, so a command that no longer works fails here. Budgets are
shrunk (fewer demo steps, iterations, rollout steps and evaluation episodes); everything else is
run as written: ``teamgail ...`` lines through ``cli.main``, ``mkdir -p`` lines, and the Python
blocks that are whole scripts (they start with an import). The repository root is put on
sys.path, as the tutorial tells users to do for their own module.
"""

from __future__ import annotations

import json
import re
import shlex
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from teamgail import cli
from teamgail.algos.ppo import PPOConfig
from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import load_demonstrations, save_demonstrations
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.run import train

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "custom_env.md"
TINY_RUN = "--num-envs 8 --ppo.rollout-steps 128 --eval-episodes 10 --checkpoint-every 1 --no-progress"
# (pattern, replacement) applied to every command and script: the tutorial's budgets made tiny.
SHRINK = [
    (r"--steps \d+", "--steps 300"),
    (r"--iterations \d+", f"--iterations 2 {TINY_RUN}"),
    (r"--episodes \d+", "--episodes 10"),
    (r"iterations=\d+\)", "iterations=1, num_envs=8, eval_episodes=5, ppo=PPOConfig(rollout_steps=64))"),
    (r"range\(50\)", "range(8)"),
]


def _blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced code block, in order."""
    return re.findall(r"```(\w+)\n(.*?)```", text, flags=re.S)


def _shrink(code: str) -> str:
    for pattern, replacement in SHRINK:
        code = re.sub(pattern, replacement, code)
    return code


def _run_command(line: str) -> None:
    words = shlex.split(line)
    if words[:2] == ["mkdir", "-p"]:
        for d in words[2:]:
            Path(d).mkdir(parents=True, exist_ok=True)
    elif words[0] == "teamgail":
        try:
            cli.main(words[1:])
        except SystemExit as e:  # tyro exits on --help and errors; a tutorial command must do neither
            assert e.code in (0, None), f"`{line}` exited with {e.code}"


def test_the_tutorial_runs_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    torch.set_num_threads(1)
    monkeypatch.syspath_prepend(str(ROOT))
    monkeypatch.chdir(tmp_path)
    ran = {"teamgail": 0, "python": 0}
    for lang, body in _blocks(DOC.read_text()):
        body = _shrink(body)
        if lang == "bash":
            for line in body.splitlines():
                if line.startswith(("teamgail ", "mkdir ")):
                    _run_command(line)
                    ran["teamgail"] += line.startswith("teamgail ")
        elif lang == "python" and body.startswith(("import ", "from ")):
            exec(compile("from teamgail.algos.ppo import PPOConfig\n" + body, str(DOC), "exec"), {})
            ran["python"] += 1
    out = capsys.readouterr().out
    assert ran == {"teamgail": 6, "python": 3}, ran  # demos, inspect, demos --from-arrays, train, eval, render
    sl = tmp_path / "runs" / "sl"
    demos = load_demonstrations(sl / "demos.h5")
    assert demos.meta.env_id == "examples.speaker_listener:make_env" and demos.num_steps >= 300
    assert demos.meta.expert == "speaker_listener_expert" and demos.success.all()  # the expert always succeeds
    # The CLI and the Python conversion of the same recording hold the same steps.
    a, b = load_demonstrations(sl / "recorded.h5"), load_demonstrations(sl / "recorded-py.h5")
    assert a.num_episodes == b.num_episodes == 8
    for agent in a.meta.agent_ids:
        np.testing.assert_array_equal(a.obs[agent], b.obs[agent])
        np.testing.assert_array_equal(a.actions[agent], b.actions[agent])
    assert "steps per episode" in out and (sl / "ours" / "checkpoint.pt").exists()
    assert (sl / "ours-py" / "summary.json").exists()
    frames = iio.imread(sl / "ours.gif", index=None)
    assert frames.ndim == 4 and frames.shape[0] >= 2 and frames.shape[-1] in (3, 4)


def test_ids_of_user_envs_reach_every_command_with_one_line_errors(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.syspath_prepend(str(ROOT))
    monkeypatch.chdir(tmp_path)
    env = "examples.speaker_listener:make_env"
    for argv, message in [
        (["demos", env, "--out", "d.h5"], "has no built-in expert"),
        (
            ["demos", "nowhere_pkg:make", "--out", "d.h5", "--expert", "examples.speaker_listener:expert_actions"],
            "No module named 'nowhere_pkg'",
        ),
        (["demos", env, "--out", "d.h5", "--from-arrays", "missing.npz"], "does not exist"),
        (["demos", env, "--out", "d.h5", "--expert", "examples.speaker_listener:MOVES"], "TeamController"),
    ]:
        with pytest.raises(SystemExit) as err:
            cli.main(argv)
        assert err.value.code == 2
        line = capsys.readouterr().err.strip()
        assert line.startswith("teamgail: error:") and "\n" not in line and message in line
    np.savez(tmp_path / "bad.npz", **{"obs/speaker_0": np.zeros((3, 4)), "actions/speaker_0": np.zeros(3, int)})
    with pytest.raises(SystemExit):
        cli.main(["demos", env, "--out", "d.h5", "--from-arrays", "bad.npz"])
    assert "missing ['listener_0']" in capsys.readouterr().err
    assert sys.path  # the fixture restores sys.path afterwards


def _recording(T: int = 20) -> tuple[dict, dict]:
    """Random flat observations and in-range actions of the example team (speaker 4 floats, listener 2)."""
    rng = np.random.default_rng(0)
    obs = {"speaker_0": rng.random((T, 4)), "listener_0": rng.random((T, 2))}
    return obs, {"speaker_0": np.zeros(T, np.int64), "listener_0": rng.integers(0, 5, T)}


def test_arrays_convert_with_ends_or_dones_and_flag_truncations(monkeypatch: pytest.MonkeyPatch) -> None:
    from teamgail.data.arrays import demonstrations_from_arrays

    monkeypatch.syspath_prepend(str(ROOT))
    env = "examples.speaker_listener:make_env"  # horizon 16
    obs, act = _recording(20)
    a = demonstrations_from_arrays(env, obs, act, episode_ends=[3, 19])
    dones = np.zeros(20, bool)
    dones[[3, 19]] = True
    b = demonstrations_from_arrays(env, obs, act, dones=dones)
    assert a.episode_lengths.tolist() == b.episode_lengths.tolist() == [4, 16]
    assert a.success.tolist() == [True, False]  # the 16-step episode reached the horizon: truncated
    cut = np.zeros(20, bool)
    cut[3] = True
    c = demonstrations_from_arrays(env, obs, act, episode_ends=[3, 19], truncated=cut)
    assert c.success.tolist() == [False, True]
    np.testing.assert_array_equal(a.obs["speaker_0"], obs["speaker_0"].astype(np.float32))
    np.testing.assert_array_equal(a.final_obs["listener_0"], a.obs["listener_0"][[3, 19]])


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"episode_ends": [3, 10]}, "last episode must end at step 19"),
        ({"episode_ends": [5, 3, 19]}, "strictly increasing"),
        ({"episode_ends": [19], "dones": np.ones(20, bool)}, "exactly one"),
        ({"actions": {"speaker_0": np.zeros(20), "listener_0": np.zeros(20)}}, "must be integers"),
        ({"actions": {"speaker_0": np.zeros(20, int), "listener_0": np.full(20, 5)}}, "outside"),
        ({"obs": {"speaker_0": np.zeros((20, 3)), "listener_0": np.zeros((20, 2))}}, r"expected \[20, 4\]"),
        ({"obs": {"speaker_0": np.zeros((20, 4)), "listener_0": np.full((20, 2), np.nan)}}, "NaN"),
    ],
)
def test_bad_arrays_are_refused_with_one_sentence(change: dict, match: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from teamgail.data.arrays import demonstrations_from_arrays
    from teamgail.data.dataset import DatasetError

    monkeypatch.syspath_prepend(str(ROOT))
    obs, act = _recording(20)
    kw = {"obs": obs, "actions": act, "episode_ends": [19], **change}
    with pytest.raises(DatasetError, match=match):
        demonstrations_from_arrays("examples.speaker_listener:make_env", **kw)


def test_a_user_env_object_in_a_module_carries_its_options(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from teamgail.envs.registry import check_env_id, make_env
    from teamgail.experiment.config import TrainConfig, resolve

    (tmp_path / "my_team_env.py").write_text(
        "from examples.speaker_listener import SpeakerListenerEnv\n"
        "from teamgail.envs.registry import UserEnv\n"
        "def make():\n    return SpeakerListenerEnv(size=3, max_cycles=30)\n"
        "harder = UserEnv(make, difficulty='hard', max_steps=9)\n"
    )
    monkeypatch.syspath_prepend(str(ROOT))
    monkeypatch.chdir(tmp_path)  # found through the current directory, as `teamgail` run from there would
    assert check_env_id("my_team_env:harder").difficulty == "hard"
    assert make_env("my_team_env:harder").spec.max_steps == 9 and make_env("my_team_env:make").spec.max_steps == 30
    assert resolve(TrainConfig(env="my_team_env:harder", method="ours")).model.comm == "attention"


@pytest.mark.parametrize("method", ["comm-lfd", "rl"])
def test_discrete_channel_baselines_train_on_a_user_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, method: str):
    """comm-lfd (K-means messages in the demos) and rl --comm-channel discrete run on a user PettingZoo env."""
    monkeypatch.syspath_prepend(str(ROOT))
    from examples.speaker_listener import SpeakerListenerExpert

    env = "examples.speaker_listener:make_env"
    demos = collect_demonstrations(env, 400, 0, controller_factory=SpeakerListenerExpert)
    save_demonstrations(tmp_path / "demos.h5", demos)
    cfg = TrainConfig(
        env=env,
        method=method,  # type: ignore[arg-type]
        comm_channel="discrete",
        iterations=2,
        num_envs=4,
        eval_every=1,
        eval_episodes=5,
        demos=str(tmp_path / "demos.h5") if method == "comm-lfd" else None,
        ppo=PPOConfig(rollout_steps=128, epochs=1),
    )
    summary = train(cfg, run_dir=tmp_path / "run")
    assert summary["iterations"] == 2 and summary["final_eval_mean_steps"] > 0
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["comm_channel"] == "discrete"
