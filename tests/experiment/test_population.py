"""Populations (``train --seeds``): each member equals its single run, per-member rates, exact resume, bad input."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import torch

from teamgail.algos import step as step_mod
from teamgail.algos.ppo import PPOConfig
from teamgail.cli import main
from teamgail.errors import TeamGailError
from teamgail.experiment import population as pop
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig
from teamgail.experiment.health import NumericalError

torch.set_num_threads(1)

# Every part a member runs: mixed discriminator, reconstruction (λ1), online BC (λ2), GAE, evaluations.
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


def _rows(run_dir: Path) -> list[dict[str, float]]:
    rows = run_mod.MetricsFile.read(run_dir / "metrics.csv")
    return [{k: float(v) for k, v in r.items() if v and not k.startswith(run_mod.TIMING_PREFIX)} for r in rows]


def _assert_same_run(a: Path, b: Path) -> None:
    ra, rb = _rows(a), _rows(b)
    assert ra and len(ra) == len(rb)
    for x, y in zip(ra, rb):
        assert x.keys() == y.keys()
        for k in x:
            assert x[k] == pytest.approx(y[k], rel=1e-4, abs=1e-6, nan_ok=True), k
    pa = torch.load(a / "checkpoint.pt", weights_only=True)["policy"]
    pb = torch.load(b / "checkpoint.pt", weights_only=True)["policy"]
    for name in pa:
        torch.testing.assert_close(pa[name], pb[name], rtol=1e-4, atol=1e-5, msg=name)


@pytest.mark.parametrize("program", ["autograd", "functional"])
def test_each_member_equals_its_single_run_for_seeds_and_a_per_member_rate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, program: str
) -> None:
    """autograd: each member's own backward (compile off); functional: the vmapped program --compile compiles,
    run uncompiled here (it is the same traced function) so the test stays fast; the single runs are eager."""
    population_tiny = TINY
    if program == "functional":
        monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
        population_tiny = dataclasses.replace(TINY, compile=True)
    members = [
        TINY,
        dataclasses.replace(TINY, seed=1),
        dataclasses.replace(TINY, seed=1, ppo=dataclasses.replace(TINY.ppo, lr=3e-3)),
        dataclasses.replace(
            TINY, seed=1, ppo=dataclasses.replace(TINY.ppo, lr_schedule="linear", reward_std="per-agent")
        ),
    ]
    names = ["seed-0", "seed-1", "seed-1-lr3e-3", "seed-1-linear"]
    summaries = pop.train_population(
        [dataclasses.replace(m, compile=population_tiny.compile) for m in members], tmp_path / "pop", names=names
    )
    assert [s["seed"] for s in summaries] == [0, 1, 1, 1]
    assert json.loads((tmp_path / "pop" / pop.INDEX).read_text())["members"] == names
    monkeypatch.undo()
    for cfg, name in zip(members, names):
        run_mod.train(cfg, run_dir=tmp_path / "single" / name)
        member = tmp_path / "pop" / name
        assert {p.name for p in member.iterdir()} >= {"config.json", "metrics.csv", "summary.json", "checkpoint.pt"}
        _assert_same_run(member, tmp_path / "single" / name)
    # The seed-1 members differ only in their rate or its schedule (and the last in its reward std), and it shows.
    last = {name: _rows(tmp_path / "pop" / name)[-1] for name in names}
    assert last["seed-1"] != last["seed-1-lr3e-3"]
    assert last["seed-1-linear"]["lr"] == pytest.approx(TINY.ppo.lr / 2) and "lr" not in last["seed-1"]
    assert last["seed-1"]["policy_loss"] != last["seed-1-linear"]["policy_loss"]


def test_a_killed_population_resumes_exactly_even_with_a_member_behind(tmp_path: Path) -> None:
    seeds = [dataclasses.replace(TINY, seed=s, iterations=3, eval_every=1) for s in (0, 1)]
    pop.train_population(seeds, tmp_path / "full")
    pop.train_population([dataclasses.replace(c, iterations=1) for c in seeds], tmp_path / "crash")
    pop.train_population([dataclasses.replace(c, iterations=2) for c in seeds], tmp_path / "mid")
    # Killed after member 1's iteration-2 checkpoint and before member 0's: member 1 is one iteration on.
    for name in ("checkpoint.pt", "metrics.csv"):
        shutil.copy(tmp_path / "mid" / "seed-1" / name, tmp_path / "crash" / "seed-1" / name)
    main(["train", "--resume", str(tmp_path / "crash"), "--iterations", "3", "--no-progress"])
    for s in ("seed-0", "seed-1"):
        _assert_same_run(tmp_path / "full" / s, tmp_path / "crash" / s)


def test_bad_seeds_and_incompatible_members_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    for bad, match in (("", "comma-separated"), ("0,,1", "comma-separated"), ("0,a", "integers"), ("1,2,1", "once")):
        with pytest.raises(TeamGailError, match=match):
            pop.parse_seeds(bad)
    assert pop.parse_seeds(" 3, 1,2") == [3, 1, 2]
    wider = dataclasses.replace(TINY, seed=1, model=ModelConfig(hidden=16, critic_hidden=8))
    with pytest.raises(TeamGailError, match=r"differ in model\.hidden"):
        pop.train_population([TINY, wider], tmp_path / "x")
    no_bc = dataclasses.replace(TINY, seed=1, imitation=dataclasses.replace(TINY.imitation, bc_weight=0.0))
    with pytest.raises(TeamGailError, match="bc_weight is 0 in some members only"):
        pop.train_population([TINY, no_bc], tmp_path / "x")
    assert not (tmp_path / "x").exists()
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--env", "pp-5x5", "--seeds", "0,0", "--out", str(tmp_path / "y")])
    assert exit_info.value.code == 2 and not (tmp_path / "y").exists()


def test_a_diverged_member_stops_alone_and_keeps_its_last_good_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = pop.RunRecorder.record

    def record(self: pop.RunRecorder, stats: dict[str, float]) -> None:
        if self.run_dir.name == "seed-1" and self.learner.iteration == 2:
            raise NumericalError("iteration 2: NaN in policy_loss; the run stopped and keeps its last checkpoint.")
        real(self, stats)

    monkeypatch.setattr(pop.RunRecorder, "record", record)
    members = [dataclasses.replace(TINY, seed=s, iterations=3) for s in (0, 1)]
    with pytest.raises(NumericalError, match="1 of 2 members stopped"):
        pop.train_population(members, tmp_path / "pop")
    assert (tmp_path / "pop" / "seed-0" / "summary.json").exists()  # the other member finished its budget
    assert not (tmp_path / "pop" / "seed-1" / "summary.json").exists()
    kept = torch.load(tmp_path / "pop" / "seed-1" / "checkpoint.pt", weights_only=True)
    assert int(kept["iteration"]) == 1  # its last good checkpoint, not overwritten
