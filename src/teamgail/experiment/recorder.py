"""What a run does around each iteration: health check, evaluation, best.pt, metrics.csv, TensorBoard, checkpoint."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any

from torch import nn

from teamgail.algos.imitation import Imitation
from teamgail.algos.trainer import Learner
from teamgail.atomic import write_text
from teamgail.experiment.best import best_eval_row, restore_best_file, score
from teamgail.experiment.build import build_env
from teamgail.experiment.checkpoint import best_state, run_state, save_checkpoint
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.evaluate import evaluate_policy
from teamgail.experiment.health import HealthMonitor, NumericalError
from teamgail.progress import progress_bar

TIMING_PREFIX = "time_"
EVAL_KEYS = ("eval_mean_steps", "eval_std_steps", "eval_success_rate", "eval_mean_return")


class RunRecorder:
    """One run's bookkeeping after each of its iterations, the same alone and as a population member.

    ``record(stats)`` checks health (a ``NumericalError`` before anything is written over, so the
    checkpoint on disk stays the last healthy state), evaluates every ``eval_every`` iterations
    and keeps best.pt, appends metrics.csv and TensorBoard, and checkpoints every
    ``checkpoint_every``; ``close`` then ``summarize`` write summary.json.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        run_dir: Path,
        learner: Learner,
        imitation: Imitation | None,
        best_record: dict[str, Any] | None,
        progress: bool = False,
    ) -> None:
        from torch.utils.tensorboard import SummaryWriter

        assert cfg.iterations is not None
        self.cfg, self.run_dir, self.learner, self.imitation = cfg, run_dir, learner, imitation
        start = learner.iteration
        self.metrics = MetricsFile(run_dir / "metrics.csv", keep_until=start)
        self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=start + 1)
        self.bar = progress_bar(cfg.iterations, f"{cfg.env} {cfg.method}", "it", initial=start, enabled=progress)
        self.t0, self.last_eval, metric = time.perf_counter(), float("nan"), cfg.best_metric
        self.best_record = best_record
        if best_record is not None:  # a resume: best.pt must be the kept iterations' best, not the dropped ones'
            restore_best_file(run_dir / "best.pt", best_record)
            best = score(best_record, metric)
        else:  # a fresh run, or a checkpoint from before best records were kept in it
            kept_best = best_eval_row(MetricsFile.read(run_dir / "metrics.csv"), metric)  # a resume repeats the rest
            best = score(kept_best, metric) if kept_best else math.inf
        self.best = math.inf if math.isnan(best) else best  # a record from before this metric was logged
        self.health, self.saved = HealthMonitor(), start
        self.modules: dict[str, nn.Module | None] = {"policy": learner.policy, "critic": learner.critic}
        if imitation is not None:
            self.modules.update(discriminator=imitation.trainer.disc, reverse=imitation.reverse)

    @property
    def finished(self) -> bool:
        """The run has done its ``cfg.iterations``."""
        assert self.cfg.iterations is not None
        return self.learner.iteration >= self.cfg.iterations

    def record(self, stats: dict[str, float]) -> None:
        """Everything after an iteration whose ``train_iteration`` stats are ``stats``."""
        cfg, run_dir, learner, imitation = self.cfg, self.run_dir, self.learner, self.imitation
        metric = cfg.best_metric
        it = learner.iteration
        problem = self.health.check(stats, self.modules)
        if problem is not None:  # before eval and checkpoint: the file on disk stays the last healthy state
            self.metrics.append(stats)  # the faulty row stays visible in metrics.csv; a resume drops it
            saved = self.saved
            kept = f"its last checkpoint (iteration {saved})" if saved else "no checkpoint (none was written yet)"
            raise NumericalError(f"iteration {it}: {problem}; the run stopped and keeps {kept}.")
        if it % cfg.eval_every == 0 or it == cfg.iterations:
            stats.update(evaluate(cfg, learner, it))
            self.last_eval = stats["eval_mean_steps"]
            if score(stats, metric) < self.best:  # strictly: the earliest of equal evaluations is kept; NaN never wins
                self.best_record = best_state(learner, self.last_eval, stats.get("eval_mean_return", math.nan))
                save_checkpoint(run_dir / "best.pt", self.best_record)
                self.best = score(stats, metric)
        self.metrics.append(stats)
        for k, v in stats.items():
            if k != "iteration" and math.isfinite(v):
                self.writer.add_scalar(k, v, it)
        if it % cfg.checkpoint_every == 0 or it == cfg.iterations:
            self.writer.flush()
            save_checkpoint(run_dir / "checkpoint.pt", run_state(learner, imitation, self.best_record))
            self.saved = it
        sps = (stats["env_steps"] / it) / max(1e-9, stats["time_iteration"])
        self.bar.set_postfix(env_steps_s=f"{sps:,.0f}", eval_steps=f"{self.last_eval:.2f}")
        self.bar.update(1)

    def close(self) -> None:
        """Close the progress bar and the TensorBoard writer (also after an error)."""
        self.bar.close()
        self.writer.close()

    def summarize(self) -> dict[str, Any]:
        """Write and return summary.json (the final and best evaluation, the budget used)."""
        summary = summarize_run(self.cfg, self.run_dir, time.perf_counter() - self.t0)
        write_text(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
        return summary


def evaluate(cfg: TrainConfig, learner: Learner, iteration: int) -> dict[str, float]:
    """Evaluate on fresh copies seeded from (seed, iteration), so training's generators are untouched."""
    eval_seed = 1_000_003 * (cfg.seed + 1) + iteration
    env = build_env(cfg, min(cfg.eval_episodes, 100), eval_seed)
    stats = evaluate_policy(
        learner.policy, env, cfg.eval_episodes, eval_seed, greedy=cfg.eval_greedy, channel=cfg.eval_channel
    )
    return {
        "eval_mean_steps": stats.mean,
        "eval_std_steps": stats.std,
        "eval_success_rate": stats.success_rate,
        "eval_mean_return": stats.mean_return,
    }


def summarize_run(cfg: TrainConfig, run_dir: Path, wall: float) -> dict[str, Any]:
    """Final and best evaluation, budget used, from metrics.csv."""
    rows = MetricsFile.read(run_dir / "metrics.csv")
    evals = [r for r in rows if r.get("eval_mean_steps") not in (None, "")]
    last = rows[-1] if rows else {}
    final = evals[-1] if evals else {}
    best = best_eval_row(rows, cfg.best_metric)
    return {
        "env": cfg.env,
        "method": cfg.method,
        "seed": cfg.seed,
        "iterations": int(float(last.get("iteration", 0))),
        "env_steps": int(float(last.get("env_steps", 0))),
        "final_eval_mean_steps": float(final.get("eval_mean_steps", "nan")),
        "final_eval_success_rate": float(final.get("eval_success_rate", "nan")),
        "final_eval_mean_return": float(final.get("eval_mean_return") or "nan"),
        "best_metric": cfg.best_metric,
        "best_eval_mean_steps": float(best.get("eval_mean_steps", "nan")),
        "best_eval_mean_return": float(best.get("eval_mean_return") or "nan"),
        "best_eval_iteration": int(float(best.get("iteration", 0))),
        "wall_seconds_last_session": wall,
        "run_dir": str(run_dir),
    }


class MetricsFile:
    """metrics.csv: a header fixed by the first row, one line appended (and flushed) per iteration.

    On resume the file is rewritten atomically with only the rows up to the checkpoint's
    iteration, so a run killed between a checkpoint and the next never duplicates rows.
    """

    def __init__(self, path: Path, keep_until: int) -> None:
        self.path = path
        rows = [r for r in self.read(path) if int(float(r["iteration"])) <= keep_until]
        self.fields: list[str] | None = list(rows[0]) if rows else None
        if rows or path.exists():
            buf = io.StringIO()
            if rows:
                w = csv.DictWriter(buf, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
            write_text(path, buf.getvalue())

    @staticmethod
    def read(path: Path) -> list[dict[str, str]]:
        """All complete rows (a torn last line from a crash is dropped)."""
        if not path.exists():
            return []
        text = Path(path).read_text()
        # Every row is written with its line end, so text after the last one is a torn write whose last
        # field may be cut short yet still parse; it is dropped rather than trusted.
        text = text[: text.rfind("\n") + 1]
        reader = csv.DictReader(io.StringIO(text, newline=""))
        rows = [r for r in reader if None not in r.values() and None not in r]
        return [r for r in rows if r.get("iteration") not in (None, "")]

    def append(self, stats: dict[str, float]) -> None:
        """Append one iteration's stats (eval columns blank when not evaluated)."""
        if self.fields is None:
            self.fields = list(stats) + [k for k in EVAL_KEYS if k not in stats]
            with open(self.path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.fields).writeheader()
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore").writerow(
                {k: repr(stats[k]) if k in stats else "" for k in self.fields}
            )
            f.flush()
            os.fsync(f.fileno())
