"""Numerical faults stop the run with one NumericalError sentence and never overwrite the last good checkpoint.

Faults are injected into real tiny runs: NaN rewards that propagate through the normaliser, the
losses and Adam into every parameter; a NaN written into a weight; rewards so large that the
gradients explode; a discriminator reported saturated. After each, the checkpoint on disk is
byte-identical to the one saved before the fault, and resuming from it (fault gone) reproduces an
uninterrupted run exactly, which proves the bad state never reached the disk.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
from pathlib import Path
from typing import Any

import pytest
import torch
from reliability_helpers import TINY, TINY_FLAGS, assert_one_line_error, metric_values, run_cli

from teamgail.experiment import health
from teamgail.experiment import recorder as recorder_mod
from teamgail.experiment import run as run_mod
from teamgail.experiment.checkpoint import load_checkpoint
from teamgail.experiment.health import HealthMonitor, NumericalError

FAULT_AT = 2  # the fault happens in iteration 2; the checkpoint of iteration 1 must survive it


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, str]]:
    torch.set_num_threads(1)
    run_dir = tmp_path_factory.mktemp("ref") / "run"
    run_mod.train(TINY, run_dir=run_dir)
    return metric_values(run_dir)


def _inject(monkeypatch: pytest.MonkeyPatch, fault: Any) -> None:
    """Run ``fault(learner, kwargs) -> stats`` instead of the real iteration at iteration FAULT_AT."""
    real = run_mod.train_iteration

    def iteration(learner: Any, **kwargs: Any) -> dict[str, float]:
        if learner.iteration + 1 == FAULT_AT:
            return fault(learner, kwargs, real)
        return real(learner, **kwargs)

    monkeypatch.setattr(run_mod, "train_iteration", iteration)


def _nan_rewards(learner: Any, kwargs: dict[str, Any], real: Any) -> dict[str, float]:
    return real(learner, reward_fn=lambda buf: buf.rewards * float("nan"))


def _nan_weight(learner: Any, kwargs: dict[str, Any], real: Any) -> dict[str, float]:
    stats = real(learner, **kwargs)
    with torch.no_grad():
        next(learner.critic.parameters()).view(-1)[0] = float("nan")
    return stats


def _huge_rewards(learner: Any, kwargs: dict[str, Any], real: Any) -> dict[str, float]:
    learner.cfg = dataclasses.replace(learner.cfg, normalize_rewards=False)
    return real(learner, reward_fn=lambda buf: buf.rewards * 1e12 - 1e12)


def _nan_loss_stat(learner: Any, kwargs: dict[str, Any], real: Any) -> dict[str, float]:
    return {**real(learner, **kwargs), "policy_loss": float("nan")}


FAULTS = {
    "nan_rewards": (_nan_rewards, "is nan"),
    "nan_weight": (_nan_weight, "parameter critic."),
    "exploding_gradients": (_huge_rewards, "exploding gradients"),
    "nan_policy_loss": (_nan_loss_stat, "policy_loss is nan"),
}


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_stops_the_run_and_keeps_the_last_good_checkpoint(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, reference: list[dict[str, str]]
) -> None:
    fault, needle = FAULTS[name]
    run_dir = tmp_path / "run"
    saved: dict[int, str] = {}
    real_save = recorder_mod.save_checkpoint

    def recording_save(path: Path, state: dict[str, Any]) -> None:
        real_save(path, state)
        saved[int(state["iteration"])] = hashlib.sha256(Path(path).read_bytes()).hexdigest()

    monkeypatch.setattr(recorder_mod, "save_checkpoint", recording_save)
    _inject(monkeypatch, fault)
    result = run_cli("train", *TINY_FLAGS, "--out", run_dir)
    line = assert_one_line_error(result, f"iteration {FAULT_AT}:", needle, "last checkpoint (iteration 1)")
    assert list(saved) == [1], line
    assert hashlib.sha256((run_dir / "checkpoint.pt").read_bytes()).hexdigest() == saved[1]
    assert int(load_checkpoint(run_dir / "checkpoint.pt")["iteration"]) == 1
    assert not (run_dir / "summary.json").exists()
    assert len(metric_values(run_dir)) == FAULT_AT  # the faulty row is kept for diagnosis

    monkeypatch.undo()  # the fault is gone: resuming from the kept checkpoint is the uninterrupted run
    assert run_cli("train", "--resume", run_dir, "--no-progress").rc == 0
    assert metric_values(run_dir) == reference


def test_saturated_discriminator_stops_after_patience(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    saturated = {"disc_acc_expert": 1.0, "disc_acc_policy": 1.0, "disc_logit_expert": 40.0, "disc_logit_policy": -35.0}
    real = run_mod.train_iteration
    monkeypatch.setattr(run_mod, "train_iteration", lambda learner, **kw: {**real(learner, **kw), **saturated})
    monkeypatch.setattr(recorder_mod, "HealthMonitor", functools.partial(HealthMonitor, saturation_patience=2))
    result = run_cli("train", *TINY_FLAGS, "--out", tmp_path / "run")
    assert_one_line_error(result, "iteration 2:", "saturated", "imitation.disc_lr", "last checkpoint (iteration 1)")


def test_health_monitor_thresholds() -> None:
    ok = {"policy_loss": 0.1, "grad_norm": 0.5, "mean_episode_length": math.nan, "success_rate": math.nan}
    m = HealthMonitor()
    assert m.check(ok, {}) is None  # no finished episode is not a fault
    assert m.check({**ok, "time_collect": math.inf}, {}) is None
    assert "value_loss is inf" in str(m.check({**ok, "value_loss": math.inf}, {}))
    assert m.check({**ok, "grad_norm": 9e3}, {}) is None
    assert "exploding" in str(m.check({**ok, "grad_norm": 2e4}, {}))
    assert m.check(ok, {"policy": torch.nn.Linear(2, 2), "reverse": None}) is None
    bad = torch.nn.Linear(2, 2)
    with torch.no_grad():
        bad.bias[1] = math.inf
    assert m.check(ok, {"disc": bad}) == "parameter disc.bias is not finite"


def test_saturation_needs_consecutive_perfect_confident_iterations() -> None:
    m = HealthMonitor(saturation_logit=20.0, saturation_patience=3)
    sat = {"disc_acc_expert": 1.0, "disc_acc_policy": 1.0, "disc_logit_expert": 25.0, "disc_logit_policy": -30.0}
    assert m.check(sat, {}) is None and m.check(sat, {}) is None
    # one iteration that is not saturated (a policy logit only -5) resets the count
    assert m.check({**sat, "disc_logit_policy": -5.0}, {}) is None
    assert m.check(sat, {}) is None and m.check(sat, {}) is None
    assert "saturated" in str(m.check(sat, {}))
    # perfect accuracy with moderate logits is a strong discriminator, not a saturated one
    m2 = HealthMonitor(saturation_patience=1)
    assert m2.check({**sat, "disc_logit_expert": 3.0}, {}) is None


def test_defaults_leave_healthy_runs_alone() -> None:
    """The thresholds sit orders of magnitude beyond what healthy runs log (docs/reliability.md)."""
    assert health.GRAD_NORM_LIMIT >= 1e3 and health.SATURATION_LOGIT >= 10 and health.SATURATION_PATIENCE >= 5
    with pytest.raises(NumericalError):
        raise NumericalError("x")
