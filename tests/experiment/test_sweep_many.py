"""Several specs in one sweep: one queue in the order given, each spec's own sweep.json, --only across specs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from teamgail.cli import main
from teamgail.errors import TeamGailError
from teamgail.experiment.spec import load_spec, select_each
from teamgail.experiment.sweep import run_sweeps

TINY_BASE = """
[base]
env = "pcp-5x5"
iterations = 2
num_envs = 16
eval_every = 1
eval_episodes = 5
checkpoint_every = 1
ppo.rollout_steps = 256
ppo.epochs = 1
imitation.demo_steps = 200
"""


def _specs(tmp_path: Path) -> tuple[Path, Path]:
    """Spec a (seed 0) and spec b (seeds 0, 1): the same variant, so their labels collide."""
    paths = []
    for name, seeds in (("a", "[0]"), ("b", "[0, 1]")):
        path = tmp_path / f"{name}.toml"
        path.write_text(f"seeds = {seeds}\n{TINY_BASE}\n[[variants]]\nname = 'ours'\nmethod = 'ours'\n")
        paths.append(path)
    return paths[0], paths[1]


def _counts(root: Path) -> dict[str, int]:
    return json.loads((root / "sweep.json").read_text())["counts"]


def test_specs_share_one_queue_and_each_keeps_its_report(tmp_path: Path) -> None:
    a, b = (load_spec(p, results=tmp_path / "res", iterations_override=1) for p in _specs(tmp_path))
    assert a.trials[0].label == b.trials[0].label  # "ours seed0" in both: rows must go by run dir
    # seed=1 exists in b only: a contributes no trial, and that is not an error.
    ra, rb = run_sweeps([a, b], workers=1, progress=False, only=["seed=1"])
    assert ra["counts"] == {"pending": 1} and rb["counts"] == {"finished": 1, "pending": 1}
    # max_trials counts over all specs, in the order given: a's trial runs, b's seed 0 waits.
    run_sweeps([a, b], workers=1, progress=False, max_trials=1)
    assert _counts(a.root) == {"finished": 1}
    assert _counts(b.root) == {"skipped": 1, "pending": 1}
    assert (a.trials[0].run_dir / "summary.json").exists() and not (b.trials[0].run_dir / "summary.json").exists()


def test_only_refuses_what_no_spec_has_and_a_spec_given_twice(tmp_path: Path) -> None:
    a, b = (load_spec(p, results=tmp_path / "res") for p in _specs(tmp_path))
    assert select_each([a, b], ["seed=1"]) == [set(), {"ours seed1"}]
    with pytest.raises(TeamGailError, match="seed=7 matches no trial of a, b"):
        select_each([a, b], ["seed=7"])
    with pytest.raises(TeamGailError, match="given twice"):
        run_sweeps([a, b, a], workers=1, progress=False)


def test_cli_sweep_takes_several_specs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _specs(tmp_path)
    main(["sweep", str(a), str(b), "--results", str(tmp_path / "res"), "--dry-run", "--only", "seed=1"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "0 of 1 trials of a" and lines[-1] == "1 of 2 trials of b"
    assert lines[1].startswith("new") and lines[1].endswith(
        str((tmp_path / "res" / "b" / "ours" / "default" / "seed1").resolve())
    )
    with pytest.raises(SystemExit):  # no spec: a one-line error, not a traceback
        main(["sweep", "--results", str(tmp_path / "res")])
    assert "at least one experiment spec" in capsys.readouterr().err
