"""Shared runs (spec ``reuse``): an identical trial stands on another spec's run; everything reads through it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from teamgail.analysis.plots import find_runs
from teamgail.errors import TeamGailError
from teamgail.experiment.replay import evaluate_run
from teamgail.experiment.shared import SHARED_FILE, data_dir, link
from teamgail.experiment.spec import load_spec
from teamgail.experiment.sweep import run_sweep, sweep_command

# One tiny pp-5x5 run of the thesis method; "first" trains it, "second" has the same arm
# (named "mixed": the method's default discriminator, stated) and one that differs (local).
TINY = """
[base]
method = "ours"
iterations = 2
num_envs = 8
eval_every = 1
eval_episodes = 4
checkpoint_every = 1
ppo.rollout_steps = 128
ppo.epochs = 1
imitation.demo_steps = 200
[grid]
env = ["pp-5x5"]
"""
FIRST = 'name = "first"\nseeds = [0]\n' + TINY + '[[variants]]\nname = "ours"\n'
SECOND = (
    'name = "second"\nseeds = [0]\nreuse = ["first"]\n' + TINY + '[[variants]]\nname = "mixed"\n'
    'imitation.discriminator = "mixed"\n[[variants]]\nname = "local"\nimitation.discriminator = "local"\n'
)


def _load(tmp_path: Path, body: str, name: str):
    path = tmp_path / f"{name}.toml"
    path.write_text(body)
    return load_spec(path, results=tmp_path / "res")


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    """first trained, then second swept: (tmp dir, first's report, second's report)."""
    tmp = tmp_path_factory.mktemp("shared")
    first = run_sweep(_load(tmp, FIRST, "first"), workers=1, progress=False)
    second = run_sweep(_load(tmp, SECOND, "second"), workers=1, progress=False)
    return tmp, first, second


def test_identical_trial_stands_on_the_other_specs_run_and_the_different_one_trains(swept) -> None:
    tmp, first, second = swept
    source = tmp / "res" / "first" / "ours" / "env=pp-5x5" / "seed0"
    mixed = tmp / "res" / "second" / "mixed" / "env=pp-5x5" / "seed0"
    local = tmp / "res" / "second" / "local" / "env=pp-5x5" / "seed0"
    rows = {r["trial"]: r for r in second["results"]}
    assert rows["mixed env=pp-5x5 seed0"]["status"] == "skipped"
    assert rows["mixed env=pp-5x5 seed0"]["same_as"] == str(source.resolve())
    assert rows["local env=pp-5x5 seed0"]["status"] == "finished" and "same_as" not in rows["local env=pp-5x5 seed0"]
    # The shared trial trained nothing: its dir holds only its label and the pointer (relative).
    assert sorted(p.name for p in mixed.iterdir()) == [SHARED_FILE, "trial.json"]
    assert not Path(json.loads((mixed / SHARED_FILE).read_text())["same_as"]).is_absolute()
    assert data_dir(mixed) == source.resolve() and data_dir(local) == local
    assert (local / "summary.json").exists()
    # The shared trial's final evaluation is the source run's.
    assert rows["mixed env=pp-5x5 seed0"]["final_eval_mean_steps"] == first["results"][0]["final_eval_mean_steps"]


def test_plots_and_eval_read_a_shared_trial_through_its_run(swept) -> None:
    tmp, _, _ = swept
    runs = {r.label: r for r in find_runs(tmp / "res" / "second")}
    assert set(runs) == {"mixed", "local"}
    (source,) = find_runs(tmp / "res" / "first")
    assert runs["mixed"].env_steps.tolist() == source.env_steps.tolist()
    assert runs["mixed"].steps.tolist() == source.steps.tolist() and runs["mixed"].finished
    mixed = tmp / "res" / "second" / "mixed" / "env=pp-5x5" / "seed0"
    a = evaluate_run(mixed, episodes=6, seed=3)
    b = evaluate_run(source.run_dir, episodes=6, seed=3)
    assert (a.mean, a.std) == (b.mean, b.std)


def test_rerun_and_dry_run_name_the_shared_run(swept) -> None:
    tmp, _, _ = swept
    again = run_sweep(_load(tmp, SECOND, "second"), workers=1, progress=False)
    assert {r["status"] for r in again["results"]} == {"skipped"}
    (tmp / "second.toml").write_text(SECOND)
    text = sweep_command([tmp / "second.toml"], "local", None, None, tmp / "res", None, None, True, False)
    source = (tmp / "res" / "first" / "ours" / "env=pp-5x5" / "seed0").resolve()
    assert f"= {source}" in text.splitlines()[0] and "done" in text.splitlines()[0]
    assert " = " not in text.splitlines()[1]  # local trained itself


def test_a_shared_trial_of_an_unfinished_run_resumes_it_where_it_lives(swept, tmp_path: Path) -> None:
    tmp, _, _ = swept
    source = tmp / "res" / "first" / "ours" / "env=pp-5x5" / "seed0"
    summary = (source / "summary.json").read_text()
    (source / "summary.json").unlink()  # as if the first spec's run had been stopped after its last checkpoint
    spec = _load(tmp, SECOND, "second")
    mixed = next(t for t in spec.trials if t.variant == "mixed")
    assert mixed.status() == "interrupted"
    report = run_sweep(spec, workers=1, progress=False, only=["variant=mixed"])
    assert report["results"][0]["status"] == "finished"
    assert (source / "summary.json").exists() and not (mixed.run_dir / "summary.json").exists()
    assert json.loads((source / "summary.json").read_text())["env_steps"] == json.loads(summary)["env_steps"]


def test_a_pointer_to_a_run_of_another_config_is_refused_with_the_file_to_delete(swept) -> None:
    tmp, _, _ = swept
    spec = _load(tmp, SECOND, "second")
    mixed = next(t for t in spec.trials if t.variant == "mixed")
    link(mixed.run_dir, tmp / "res" / "second" / "local" / "env=pp-5x5" / "seed0")  # the local run
    try:
        report = run_sweep(spec, workers=1, progress=False, only=["variant=mixed"])
        row = report["results"][0]
        assert row["status"] == "failed" and "different config" in row["error"] and SHARED_FILE in row["error"]
        assert (tmp / "res" / "second" / "local" / "env=pp-5x5" / "seed0" / "summary.json").exists()
    finally:
        link(mixed.run_dir, tmp / "res" / "first" / "ours" / "env=pp-5x5" / "seed0")


def test_a_broken_pointer_fails_its_trial_and_the_sweep_goes_on(swept) -> None:
    tmp, _, _ = swept
    spec = _load(tmp, SECOND, "second")
    mixed = next(t for t in spec.trials if t.variant == "mixed")
    pointer = mixed.run_dir / SHARED_FILE
    good = pointer.read_text()
    pointer.write_text("{not json")
    try:
        report = run_sweep(spec, workers=1, progress=False)
        rows = {r["trial"]: r for r in report["results"]}
        assert rows[mixed.label]["status"] == "failed" and "not a valid shared-run file" in rows[mixed.label]["error"]
        assert rows["local env=pp-5x5 seed0"]["status"] == "skipped"
        # The dry run lists the broken trial with its error and still lists the others.
        (tmp / "second.toml").write_text(SECOND)
        dry = sweep_command([tmp / "second.toml"], "local", None, None, tmp / "res", None, None, True, False)
        listing = dry.splitlines()
        assert listing[0].startswith("broken") and "not a valid shared-run file" in listing[0]
        assert listing[1].startswith("done") and listing[-1] == "2 of 2 trials of second"
    finally:
        pointer.write_text(good)
        (mixed.run_dir / "error.txt").unlink(missing_ok=True)


def test_broken_pointers_are_one_line_errors(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / SHARED_FILE).write_text("{not json")
    with pytest.raises(TeamGailError, match="not a valid shared-run file"):
        data_dir(run)
    (run / SHARED_FILE).write_text(json.dumps({"same_as": 3}))
    with pytest.raises(TeamGailError, match="not a valid shared-run file"):
        data_dir(run)
    link(run, tmp_path / "nothing")
    with pytest.raises(TeamGailError, match="holds no run"):
        data_dir(run)
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text("{}")
    link(other, run)
    link(run, other)
    with pytest.raises(TeamGailError, match="itself a shared run"):
        data_dir(run)


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ('reuse = "first"\n' + TINY, "reuse must be a list of spec names"),
        ('reuse = ["../x"]\n' + TINY, "reuse"),
        ('kind = "expert"\nreuse = ["first"]\n[base]\nenv = "pp-5x5"\n', "training specs only"),
    ],
)
def test_bad_reuse_is_refused_when_the_spec_loads(tmp_path: Path, body: str, needle: str) -> None:
    with pytest.raises(TeamGailError, match=needle):
        _load(tmp_path, body, "bad")


def test_ray_backend_shares_the_same_way(swept) -> None:
    pytest.importorskip("ray")
    tmp, _, _ = swept
    third = SECOND.replace('name = "second"', 'name = "third"').split('[[variants]]\nname = "local"')[0]
    report = run_sweep(_load(tmp, third, "third"), backend="ray", workers=1, progress=False)
    (row,) = report["results"]
    source = (tmp / "res" / "first" / "ours" / "env=pp-5x5" / "seed0").resolve()
    assert row["status"] == "skipped" and row["same_as"] == str(source)
