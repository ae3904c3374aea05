"""``--device``: auto picks the accelerator when torch sees one, cuda without one is refused in one sentence, and
the device is how a run executes (like compile), so it resumes and matches spec trials whatever it was."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from teamgail.algos.ppo import PPOConfig
from teamgail.errors import TeamGailError
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import TrainConfig, resolve
from teamgail.experiment.device import check_device
from teamgail.experiment.shared import same_config

ONE = TrainConfig(
    env="pp-5x5",
    iterations=1,
    num_envs=8,
    eval_every=1,
    eval_episodes=2,
    checkpoint_every=1,
    ppo=PPOConfig(rollout_steps=64, epochs=1),
)


@pytest.mark.parametrize(("seen", "want"), [(False, "cpu"), (True, "cuda")])
def test_auto_is_the_accelerator_when_torch_sees_one(monkeypatch: pytest.MonkeyPatch, seen: bool, want: str) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: seen)
    assert check_device("auto") == want
    assert check_device("cpu") == "cpu"


def test_cuda_without_an_accelerator_and_unknown_devices_are_one_sentence(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(TeamGailError, match="needs an accelerator") as err:
        check_device("cuda")
    assert "\n" not in str(err.value) and "--device cpu" in str(err.value)
    with pytest.raises(TeamGailError, match="one of auto, cpu, cuda"):
        check_device("tpu")
    with pytest.raises(TeamGailError, match="one of auto, cpu, cuda"):
        resolve(dataclasses.replace(ONE, device="tpu"))  # type: ignore[arg-type]
    # A saved config naming cuda still resolves here (eval, plot and report read it on any machine).
    assert resolve(dataclasses.replace(ONE, device="cuda")).device == "cuda"


def test_auto_trains_on_this_cpu_and_records_the_device_it_used(tmp_path: Path) -> None:
    if torch.cuda.is_available():
        pytest.skip("an accelerator is present: auto would use it")
    run_mod.train(dataclasses.replace(ONE, device="auto"), run_dir=tmp_path / "run")
    assert json.loads((tmp_path / "run" / "provenance.json").read_text())["device"] == "cpu"
    assert json.loads((tmp_path / "run" / "config.json").read_text())["device"] == "auto"
    # The device is how the run executes: a spec trial asking for another one stands on this run.
    assert same_config(dataclasses.replace(ONE, device="cpu"), tmp_path / "run" / "config.json")
    assert not same_config(dataclasses.replace(ONE, device="cpu", seed=1), tmp_path / "run" / "config.json")
    summary = run_mod.resume(tmp_path / "run", iterations=2, device="cpu")
    assert summary["iterations"] == 2
