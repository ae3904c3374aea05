"""Specs and sweeps: parsing and validation, local pool, skip/resume, failure recording, Ray backend, several specs."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from teamgail.errors import TeamGailError
from teamgail.experiment import run as run_mod
from teamgail.experiment import sweep as sweep_mod
from teamgail.experiment.config import TrainConfig, resolve, to_dict
from teamgail.experiment.lock import run_lock
from teamgail.experiment.spec import load_spec, select, select_each
from teamgail.experiment.sweep import run_sweep, run_sweeps

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"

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


def _spec(tmp_path: Path, body: str, name: str = "tiny") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(body)
    return path


def _two_by_two(tmp_path: Path) -> Path:
    """2 discriminators × 2 seeds of the thesis method on pcp-5x5, a few seconds each."""
    return _spec(
        tmp_path,
        "seeds = [0, 1]\n" + TINY_BASE + '\n[grid]\nimitation.discriminator = ["local", "mixed"]\n'
        '\n[[variants]]\nname = "ours"\nmethod = "ours"\n',
    )


def test_spec_expands_variants_grid_and_seeds_deterministically(tmp_path: Path) -> None:
    body = (
        'name = "demo"\nseeds = [2, 0]\n[base]\niterations = 3\nimitation.bc = "none"\n'
        '[grid]\nenv = ["pp-5x5", "fc-5x5"]\nppo.lr = [0.001, 0.0001]\n'
        '[[variants]]\nname = "ours"\nmethod = "ours"\n'
        '[[variants]]\nname = "rl"\nmethod = "rl"\ncomm_channel = "discrete"\n'
    )
    spec = load_spec(_spec(tmp_path, body), results=tmp_path / "res")
    assert spec.name == "demo" and len(spec.trials) == 2 * 2 * 2 * 2
    first = spec.trials[0]
    assert first.run_dir == (tmp_path / "res" / "demo" / "ours" / "env=pp-5x5,ppo.lr=0.001" / "seed2").resolve()
    assert isinstance(first.config, TrainConfig)
    assert (first.config.method, first.config.seed, first.config.iterations) == ("ours", 2, 3)
    assert first.config.ppo.lr == 0.001 and first.config.imitation.bc == "none"
    rl = [t for t in spec.trials if t.variant == "rl"]
    assert all(t.config.comm_channel == "discrete" for t in rl)
    assert len({t.run_dir for t in spec.trials}) == len(spec.trials)
    again = load_spec(_spec(tmp_path, body), results=tmp_path / "res")
    assert [t.run_dir for t in again.trials] == [t.run_dir for t in spec.trials]
    smoke = load_spec(_spec(tmp_path, body), results=tmp_path / "res", iterations_override=1)
    assert smoke.root.name == "demo@it1" and all(t.config.iterations == 1 for t in smoke.trials)


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("[base]\nimitation.discriminatr = 'local'\n", "unknown field"),
        ("[base]\nmethod = 'magic'\n", "method must be one of"),
        ("[base]\nnum_envs = 0\n", "num_envs must be a positive integer"),
        ("[base]\nenv = 'pp-7x7'\n", "pp-7x7"),
        ("[base]\nseed = 3\n", "list the seeds"),
        ("seeds = [0, 0]\n", "duplicates"),
        ("colour = 'red'\n", "unknown top-level"),
        ("[grid]\nenv = 'pp-5x5'\n", "non-empty list"),
        ("[grid]\nenv = ['pp-5x5']\n[[variants]]\nname = 'a'\nenv = 'fc-5x5'\n", "both set env"),
        ("[[variants]]\nname = 'a'\n[[variants]]\nname = 'a'\n", "two variants"),
        ("[[variants]]\nname = '../up'\n", "plain name"),
        ("[base]\nmethod = 'ours'\ncomm_channel = 'discrete'\n", "only available with method 'rl'"),
        ("[base\n", "not valid TOML"),
    ],
)
def test_bad_specs_fail_with_one_clear_error(tmp_path: Path, body: str, needle: str) -> None:
    with pytest.raises(TeamGailError, match=needle) as err:
        load_spec(_spec(tmp_path, body, name="bad"), results=tmp_path)
    assert "\n" not in str(err.value) and "bad.toml" in str(err.value)


@pytest.mark.parametrize(
    ("name", "trials"),
    [
        ("fig2", 36),
        ("fig3", 72),
        ("fig4", 45),
        ("fig5", 30),
        ("fig6", 54),
        ("table2", 9),
        ("grid", 864),
        ("disc_lr", 18),
        ("disc_lr_10x10", 6),
        ("control", 9),
        ("policy_lr", 9),
        ("reward", 9),
        ("absorbing", 45),
        ("pretrain_lr", 9),
        ("kl_stop", 18),
        ("grid-easy", 108),
        ("engine_check", 6),
        ("disc_schedule", 6),
        ("channel", 108),
        ("channel_pcp5", 9),
        ("channel_fc5", 3),
    ],
)
def test_checked_in_specs_validate(tmp_path: Path, name: str, trials: int) -> None:
    spec = load_spec(EXPERIMENTS / f"{name}.toml", results=tmp_path)
    assert len(spec.trials) == trials
    seeds = {t.seed for t in spec.trials}
    assert seeds == {0} if name == "table2" else seeds == {0, 1, 2}


def test_every_checked_in_spec_is_validated_above() -> None:
    marks = next(m for m in test_checked_in_specs_validate.pytestmark if m.name == "parametrize")
    not_specs = {"report", "claims"}  # `teamgail report`'s tables and the thesis' claims
    assert {name for name, _ in marks.args[1]} == {p.stem for p in EXPERIMENTS.glob("*.toml")} - not_specs


def test_fig_specs_encode_the_thesis_settings(tmp_path: Path) -> None:
    from teamgail.experiment.config import resolve

    fig2 = load_spec(EXPERIMENTS / "fig2.toml", results=tmp_path)
    assert {t.variant for t in fig2.trials} == {"ours", "comm-lfd", "rl", "nocomm-lfd"}
    assert all(resolve(t.config).imitation.bc == "none" and t.config.iterations == 500 for t in fig2.trials)
    fig3 = [resolve(t.config) for t in load_spec(EXPERIMENTS / "fig3.toml", results=tmp_path).trials]
    assert all(c.online_bc_weight > 0 and c.iterations == 200 for c in fig3)
    fig4 = [resolve(t.config) for t in load_spec(EXPERIMENTS / "fig4.toml", results=tmp_path).trials]
    assert {c.imitation.discriminator for c in fig4} == {"local", "central", "mixed"}
    assert all(c.online_bc_weight == 0 for c in fig4)
    fig6 = [resolve(t.config) for t in load_spec(EXPERIMENTS / "fig6.toml", results=tmp_path).trials]
    assert all(c.online_bc_weight > 0 for c in fig6 if c.imitation.bc == "online")


def test_local_pool_sweep_then_skip_finished(tmp_path: Path) -> None:
    spec = load_spec(_two_by_two(tmp_path), results=tmp_path / "res")
    t0 = time.perf_counter()
    report = run_sweep(spec, workers=2, progress=False)
    wall = time.perf_counter() - t0
    assert report["counts"] == {"finished": 4}, report
    for t in spec.trials:
        assert (t.run_dir / "summary.json").is_file() and not (t.run_dir / "error.txt").exists()
        info = json.loads((t.run_dir / "trial.json").read_text())
        assert info["point"] == {"imitation.discriminator": t.config.imitation.discriminator}
    assert json.loads((spec.root / "sweep.json").read_text())["counts"] == {"finished": 4}
    print(f"local 2x2 sweep, 2 workers: {wall:.1f} s")
    stamps = {t.run_dir: (t.run_dir / "metrics.csv").stat().st_mtime_ns for t in spec.trials}
    again = run_sweep(spec, workers=2, progress=False)
    assert again["counts"] == {"skipped": 4}
    assert all((d / "metrics.csv").stat().st_mtime_ns == s for d, s in stamps.items())


def test_interrupted_trial_is_resumed_exactly(tmp_path: Path, killed_at: Callable[[int], Any]) -> None:
    body = "seeds = [0]\n" + TINY_BASE.replace("iterations = 2", "iterations = 3") + '[[variants]]\nname = "rl"\n'
    spec = load_spec(_spec(tmp_path, body), results=tmp_path / "res")
    (trial,) = spec.trials
    reference = run_mod.train(trial.config, run_dir=tmp_path / "reference")
    with killed_at(3):
        run_sweep(spec, workers=1, progress=False)
    assert trial.status() == "interrupted"
    report = run_sweep(spec, workers=1, progress=False)
    assert report["counts"] == {"finished": 1}
    strip = lambda rows: [{k: v for k, v in r.items() if not k.startswith("time_")} for r in rows]  # noqa: E731
    got = strip(run_mod.MetricsFile.read(trial.run_dir / "metrics.csv"))
    want = strip(run_mod.MetricsFile.read(tmp_path / "reference" / "metrics.csv"))
    assert got == want
    assert json.loads((trial.run_dir / "summary.json").read_text())["env_steps"] == reference["env_steps"]


def test_failing_trial_recorded_while_the_others_finish(tmp_path: Path) -> None:
    body = (
        "seeds = [0]\n" + TINY_BASE + '\n[[variants]]\nname = "ok"\nmethod = "ours"\n'
        '\n[[variants]]\nname = "broken"\nmethod = "ours"\ndemos = "/nonexistent/demos.h5"\n'
    )
    spec = load_spec(_spec(tmp_path, body), results=tmp_path / "res")
    report = run_sweep(spec, workers=1, progress=False)  # in-process; the pool runs the same run_trial
    assert report["counts"] == {"finished": 1, "failed": 1}
    broken = next(t for t in spec.trials if t.variant == "broken")
    row = next(r for r in report["results"] if r["status"] == "failed")
    assert row["run_dir"] == str(broken.run_dir) and "nonexistent" in row["error"]
    assert "Traceback" in (broken.run_dir / "error.txt").read_text()
    ok = next(t for t in spec.trials if t.variant == "ok")
    assert (ok.run_dir / "summary.json").is_file()


def test_changed_spec_is_not_mistaken_for_a_finished_run(tmp_path: Path) -> None:
    body = "seeds = [0]\n" + TINY_BASE + '[[variants]]\nname = "rl"\n'
    path = _spec(tmp_path, body)
    assert run_sweep(load_spec(path, results=tmp_path / "res"), workers=1, progress=False)["counts"] == {"finished": 1}
    path.write_text(body.replace("eval_episodes = 5", "eval_episodes = 6"))
    report = run_sweep(load_spec(path, results=tmp_path / "res"), workers=1, progress=False)
    assert report["counts"] == {"failed": 1} and "different config" in report["results"][0]["error"]


def test_max_trials_leaves_the_rest_pending(tmp_path: Path) -> None:
    spec = load_spec(_two_by_two(tmp_path), results=tmp_path / "res", iterations_override=1)
    report = run_sweep(spec, workers=1, max_trials=1, progress=False)
    assert report["counts"] == {"finished": 1, "pending": 3}


@pytest.mark.slow
def test_compatible_trials_pack_into_populations_and_finish_as_their_own_runs(tmp_path: Path) -> None:
    spec = load_spec(_two_by_two(tmp_path), results=tmp_path / "res")
    groups = sweep_mod.pack(spec.trials, 3)  # seeds and discriminators differ outside the batched step
    assert [len(g) for g in groups] == [3, 1] and [t for g in groups for t in g] == list(spec.trials)
    assert [len(g) for g in sweep_mod.pack(spec.trials, 1)] == [1, 1, 1, 1]
    with pytest.raises(TeamGailError, match="population-size"):
        sweep_mod.pack(spec.trials, 0)
    # A group whose trial another process has taken since packing runs each trial alone (busy, not failed).
    taken = spec.trials[0].run_dir
    taken.mkdir(parents=True)
    with run_lock(taken):  # another sweep's run of it has started: its config is there, its lock held
        (taken / "config.json").write_text(json.dumps(to_dict(resolve(spec.trials[0].config))))
        rows = sweep_mod.run_group(list(spec.trials[:2]))
    assert [r["status"] for r in rows] == ["busy", "finished"]
    (taken / "config.json").unlink()
    report = run_sweep(spec, workers=1, progress=False, population_size=4)
    assert report["counts"] == {"finished": 3, "skipped": 1}, report
    for t in spec.trials:
        assert (t.run_dir / "summary.json").is_file() and (t.run_dir / "trial.json").is_file()
        assert not (t.run_dir / "population.json").exists()  # each member is a run of its own
    assert run_sweep(spec, workers=1, progress=False, population_size=4)["counts"] == {"skipped": 4}
    assert not any((t.run_dir / "error.txt").exists() for t in spec.trials)


@pytest.mark.parametrize("population_size", [1, 2])
def test_ray_backend_runs_the_same_trials(tmp_path: Path, population_size: int) -> None:
    """Ray Tune on a local instance (start-up alone takes ~10 s); the same run dirs, then skipped."""
    pytest.importorskip("ray")
    spec = load_spec(_two_by_two(tmp_path), results=tmp_path / "res", iterations_override=1)
    t0 = time.perf_counter()
    report = run_sweep(spec, backend="ray", workers=2, progress=False, population_size=population_size)
    print(f"ray 2x2 sweep, 2 workers: {time.perf_counter() - t0:.1f} s")
    assert report["counts"] == {"finished": 4}, report
    assert all((t.run_dir / "summary.json").is_file() for t in spec.trials)
    assert run_sweep(spec, backend="ray", workers=2, progress=False)["counts"] == {"skipped": 4}


def test_only_selects_trials_and_refuses_unknown_keys_and_values(tmp_path: Path) -> None:
    spec = load_spec(EXPERIMENTS / "fig2.toml", results=tmp_path / "res")
    ours_pp = select(spec, ["variant=ours", "env=pp-5x5", "env=fc-5x5", "seed=1"])
    assert ours_pp == {"ours env=pp-5x5 seed1", "ours env=fc-5x5 seed1"}
    assert select(spec, []) == {t.label for t in spec.trials}
    for bad, needle in [
        ("variant=rll", "variant is one of"),
        ("colour=red", "known: variant, seed, env"),
        ("env", "KEY=VALUE"),
    ]:
        with pytest.raises(TeamGailError, match=needle):
            select(spec, [bad])


def test_only_runs_the_selection_and_leaves_the_rest_pending(tmp_path: Path) -> None:
    spec = load_spec(_two_by_two(tmp_path), results=tmp_path / "res", iterations_override=1)
    report = run_sweep(spec, workers=1, progress=False, only=["seed=1", "imitation.discriminator=local"])
    assert report["counts"] == {"finished": 1, "pending": 3}
    done = [r["trial"] for r in report["results"] if r["status"] == "finished"]
    assert done == ["ours imitation.discriminator=local seed1"]


def test_progress_counts_iterations_from_the_metrics_files(tmp_path: Path) -> None:
    from teamgail.experiment.sweep_progress import SweepProgress, iterations_done

    spec = load_spec(_two_by_two(tmp_path), results=tmp_path / "res")
    trials = spec.trials
    assert iterations_done(trials) == 0
    trials[1].run_dir.mkdir(parents=True)
    (trials[1].run_dir / "metrics.csv").write_text("iteration,x\n1,0\n2,0\n")
    with SweepProgress(trials, enabled=True, poll_s=0.02) as bar:
        assert bar.total == 4 * 2 and bar.bar.n == 2
        with open(trials[1].run_dir / "metrics.csv", "a") as f:
            f.write("3,0\n")
        deadline = time.time() + 5
        while bar.bar.n != 3 and time.time() < deadline:  # the poller picks the new row up
            time.sleep(0.02)
        assert bar.bar.n == 3
        bar.trial_done({"trial": trials[0].label, "status": "failed", "error": "boom"})
        bar.trial_done({"trial": trials[1].label, "status": "finished", "error": ""})
        assert (bar.done, bar.failed) == (2, 1)
    import pickle

    copy = pickle.loads(pickle.dumps(bar))  # Ray Tune pickles its callbacks, which hold the bar
    assert (copy.done, copy.failed, copy.total) == (2, 1, 8)


def test_progress_totals_the_preset_iterations_of_specs_that_leave_them_unset() -> None:
    """fig4 sets no iterations (the presets: 500 easy, 200 medium); the bar crashed on None before."""
    from teamgail.experiment.sweep_progress import SweepProgress

    spec = load_spec(EXPERIMENTS / "fig4.toml")
    assert all(t.config.iterations is None for t in spec.trials)
    easy = sum(1 for t in spec.trials if dict(t.point)["env"].endswith("5x5"))
    with SweepProgress(spec.trials, enabled=False) as bar:
        assert bar.total == 500 * easy + 200 * (len(spec.trials) - easy)


def test_a_trial_another_process_is_running_is_left_alone(tmp_path: Path) -> None:
    pytest.importorskip("fcntl")
    from teamgail.experiment.lock import run_lock

    spec = load_spec(_two_by_two(tmp_path), results=tmp_path / "res", iterations_override=1)
    busy = spec.trials[0]
    busy.run_dir.mkdir(parents=True)
    with run_lock(busy.run_dir):  # as a second sweep over the same spec would find it
        report = run_sweep(spec, workers=1, progress=False)
    assert report["counts"] == {"busy": 1, "finished": 3}
    assert not (busy.run_dir / "error.txt").exists() and not (busy.run_dir / "config.json").exists()
    assert run_sweep(spec, workers=1, progress=False)["counts"] == {"finished": 1, "skipped": 3}


def test_switching_compile_or_threads_keeps_a_finished_run(tmp_path: Path) -> None:
    # How a run executes (compile, torch_threads) is not part of its identity: the finished run counts.
    body = "seeds = [0]\n" + TINY_BASE + '[[variants]]\nname = "rl"\n'
    path = _spec(tmp_path, body)
    assert run_sweep(load_spec(path, results=tmp_path / "res"), workers=1, progress=False)["counts"] == {"finished": 1}
    path.write_text(body.replace("[base]\n", "[base]\ncompile = true\ntorch_threads = 2\n"))
    spec = load_spec(path, results=tmp_path / "res")
    assert spec.trials[0].config.compile is True  # the switch reached the trial's config
    assert run_sweep(spec, workers=1, progress=False)["counts"] == {"skipped": 1}


def test_sweep_compile_flag_switches_every_train_trial(tmp_path: Path) -> None:
    from teamgail.experiment.sweep import with_compile

    body = "seeds = [0, 1]\n" + TINY_BASE + '[[variants]]\nname = "rl"\n'
    spec = load_spec(_spec(tmp_path, body), results=tmp_path / "res")
    assert not any(t.config.compile for t in spec.trials)
    on = with_compile(spec)
    assert all(t.config.compile for t in on.trials)
    assert [t.run_dir for t in on.trials] == [t.run_dir for t in spec.trials]  # same runs, executed differently


# --- several specs in one sweep ------------------------------------------------------------------


def _specs(tmp_path: Path) -> tuple[Path, Path]:
    """Spec a (seed 0) and spec b (seeds 0, 1): the same variant, so their labels collide."""
    paths = []
    for name, seeds in (("a", "[0]"), ("b", "[0, 1]")):
        path = tmp_path / f"{name}.toml"
        path.write_text(f"seeds = {seeds}\n{TINY_BASE}\n[[variants]]\nname = 'ours'\nmethod = 'ours'\n")
        paths.append(path)
    return paths[0], paths[1]


def _sweep_counts(root: Path) -> dict[str, int]:
    return json.loads((root / "sweep.json").read_text())["counts"]


def test_specs_share_one_queue_and_each_keeps_its_report(tmp_path: Path) -> None:
    a, b = (load_spec(p, results=tmp_path / "res", iterations_override=1) for p in _specs(tmp_path))
    assert a.trials[0].label == b.trials[0].label  # "ours seed0" in both: rows must go by run dir
    # seed=1 exists in b only: a contributes no trial, and that is not an error.
    ra, rb = run_sweeps([a, b], workers=1, progress=False, only=["seed=1"])
    assert ra["counts"] == {"pending": 1} and rb["counts"] == {"finished": 1, "pending": 1}
    # max_trials counts over all specs, in the order given: a's trial runs, b's seed 0 waits.
    run_sweeps([a, b], workers=1, progress=False, max_trials=1)
    assert _sweep_counts(a.root) == {"finished": 1}
    assert _sweep_counts(b.root) == {"skipped": 1, "pending": 1}
    assert (a.trials[0].run_dir / "summary.json").exists() and not (b.trials[0].run_dir / "summary.json").exists()


def test_only_refuses_what_no_spec_has_and_a_spec_given_twice(tmp_path: Path) -> None:
    a, b = (load_spec(p, results=tmp_path / "res") for p in _specs(tmp_path))
    assert select_each([a, b], ["seed=1"]) == [set(), {"ours seed1"}]
    with pytest.raises(TeamGailError, match="seed=7 matches no trial of a, b"):
        select_each([a, b], ["seed=7"])
    with pytest.raises(TeamGailError, match="given twice"):
        run_sweeps([a, b, a], workers=1, progress=False)


def test_cli_sweep_takes_several_specs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from teamgail.cli import main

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
