"""How much the sighted agents' messages tell about where the target (prey, fire) is: decoded from them alone.

.venv/bin/python studies/channel_content.py RUN_DIR [RUN_DIR ...] [--episodes 300] [--history 1]
    [--kmeans] [--out results/channel-content-ENV.json]

The blind agents need one fact they cannot sense: where the target is — the prey's cell in
Predator-Prey and Predator-Capture-Prey (static within an episode), the fire in FireCommander
(here the centroid of the burning cells, which spread). Whatever channel a team uses, the question
is whether its messages carry that fact. For each run (a finished run's ``checkpoint.pt``) the
script plays ``--episodes`` fresh episodes (sampled actions, a fixed seed, each env copy its share
of them) and records at every step the messages the sighted class sends — the Discrete(26) symbol
of the discrete-channel runs (``comm-lfd``, ``rl``), one-hot, or the differentiable channel's
message vectors (thesis §4.2), reduced by PCA to 64 dimensions — with the target's position.
``--kmeans`` (prey envs only) adds the symbols the ``comm-lfd`` baseline is taught
(``data.kmeans_comm``) on the first run's demonstrations, with each terminated demo episode's
prey cell read from the predators' final positions (they all stand on it).

Gradient-boosted trees (scikit-learn's HistGradientBoostingRegressor, early-stopped) regress the
target's x and y from one step's messages (``--history K``: from the last K steps' messages, what a
receiver with memory could piece together), the episodes split 70/30 into train and test so no
episode is in both. Per source it prints, on the test steps:

- ``R²``: the share of the target position's variance (x and y pooled) the messages explain; 0 is
  the chance decoder (always the train set's mean position), 1 a perfect one;
- ``seen``: the share of test steps by which some sighted agent has had the target in its window,
  the most any message could know (without luck); R², the mean Manhattan error of the decoded
  position (chance's beside it) and, for the prey, the share of steps whose rounded decoded
  position is its cell exactly, on those steps alone.

Each figure is also given decoded from the speakers' own positions instead of their messages, the
reference: the sighted agents close in on the target, so a channel that only said where its
speakers are would score that much. A figure above the reference is what the messages say about
the target itself.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

# The recording and the targets live in the library (``teamgail probe`` uses them too).
from teamgail.analysis.probe import (
    TRAIN_SHARE,
    Record,
    one_hot,
    rollout_record,
    sees_target,
    speaker,
    target_xy,
    with_history,
)
from teamgail.atomic import write_text
from teamgail.data.dataset import Demonstrations
from teamgail.errors import TeamGailError
from teamgail.experiment.build import demo_spec
from teamgail.experiment.replay import load_run_policy
from teamgail.experiment.run import demonstrations
from teamgail.experiment.shared import data_dir
from teamgail.spaces import TeamSpec

__all__ = ["Record", "one_hot", "rollout_record", "sees_target", "speaker", "target_xy", "with_history"]

if TYPE_CHECKING:  # sklearn is imported where the decoder is fitted
    from sklearn.pipeline import Pipeline

PCA_DIMS = 64
"""Wide message vectors are reduced to this many principal components before the trees."""


def kmeans_record(demos: Demonstrations, spec: TeamSpec) -> Record:
    """The K-means symbols ``comm-lfd`` is taught, on the terminated demo episodes (prey cell from final positions)."""
    from teamgail.data.kmeans_comm import cluster_messages  # lazy: imports scikit-learn

    name, target = speaker(spec)
    if target != "prey":
        raise TeamGailError(f"--kmeans needs a prey env (its cell is in the demos), not {spec.env_id}.")
    m = demos.meta
    cols = [i for i, c in enumerate(m.agent_classes) if c == name]
    size = spec.grid_size
    final = np.stack([demos.final_obs[m.agent_ids[i]][:, :2] for i in cols], 1)  # [episodes, K, 2]
    xy = np.rint((final + 1) / 2 * (size - 1)).astype(np.float64)  # [episodes, K, 2]
    ends = demos.episode_starts + demos.episode_lengths - 1
    ok = demos.terminated[ends] & np.all(xy == xy[:, :1], axis=(1, 2))  # all predators on one cell: the prey's
    episode = np.repeat(np.arange(len(demos.episode_starts)), demos.episode_lengths)
    sighted = np.any(np.stack([sees_target(spec, demos.obs[m.agent_ids[i]]) for i in cols], 1), axis=1)
    seen = np.zeros_like(sighted)
    for start, length in zip(demos.episode_starts, demos.episode_lengths):
        seen[start : start + length] = np.maximum.accumulate(sighted[start : start + length])
    feats = one_hot(cluster_messages(demos)[:, cols])
    pos = np.concatenate([demos.obs[m.agent_ids[i]][:, :2] for i in cols], 1)
    rows = ok[episode]
    return Record(feats[rows], xy[episode, 0][rows], episode[rows], seen[rows], pos[rows])


def fit_decoder(x: np.ndarray, xy: np.ndarray, seed: int) -> list[Pipeline]:
    """Gradient-boosted regressors of the target's x and y [S, 2] from features ``x`` [S, F] (wide ones: PCA first)."""
    from sklearn.decomposition import PCA
    from sklearn.ensemble import HistGradientBoostingRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    one_hot_input = bool(np.isin(x, (0.0, 1.0)).all())
    reduce = [StandardScaler(), PCA(PCA_DIMS, random_state=seed)] if x.shape[1] > PCA_DIMS and not one_hot_input else []
    # Early stopping on a held-out 10 % keeps the trees from learning episodes by heart (targets repeat within one).
    return [
        make_pipeline(*reduce, HistGradientBoostingRegressor(early_stopping=True, random_state=seed)).fit(x, xy[:, k])
        for k in range(2)
    ]


def decode(rec: Record, features: np.ndarray, seed: int = 0) -> dict[str, float]:
    """Fit the decoder from ``features`` [S, F] on 70 % of the episodes, score it on the rest (see the module doc)."""
    eps = np.unique(rec.episode)
    train = np.isin(rec.episode, np.random.default_rng(seed).permutation(eps)[: round(TRAIN_SHARE * len(eps))])
    test = ~train
    xy = rec.target
    models = fit_decoder(features[train], xy[train], seed)
    pred = np.stack([m.predict(features[test]) for m in models], 1)
    truth, seen = xy[test], rec.seen[test]
    mean = xy[train].mean(0)  # the chance decoder: the train set's mean target position
    lims = xy[train].min(0), xy[train].max(0)  # the grid, as the train targets span it

    def r2(rows: np.ndarray) -> float:
        return float(1 - ((pred[rows] - truth[rows]) ** 2).sum() / ((mean - truth[rows]) ** 2).sum())

    def error(p: np.ndarray, rows: np.ndarray) -> float:
        return float(np.abs(p - truth[rows]).sum(-1).mean())

    everything = np.ones(len(truth), bool)
    return {
        "train_steps": int(train.sum()),
        "test_steps": int(test.sum()),
        "test_episodes": len(np.unique(rec.episode[test])),
        "r2": r2(everything),
        "error": error(pred, everything),
        "chance_error": error(np.broadcast_to(mean, truth.shape), everything),
        "seen": float(seen.mean()),
        "r2_seen": r2(seen) if seen.any() else float("nan"),
        "error_seen": error(pred[seen], seen) if seen.any() else float("nan"),
        "chance_error_seen": error(np.broadcast_to(mean, truth[seen].shape), seen) if seen.any() else float("nan"),
        # A cell only where the target is one (the prey; a fire's centroid is not).
        "exact_seen": float((np.clip(np.rint(pred[seen]), *lims) == truth[seen]).all(1).mean())
        if seen.any() and np.array_equal(xy, np.rint(xy))
        else float("nan"),
    }


def score(rec: Record, history: int = 1, seed: int = 0) -> dict[str, object]:
    """The decoder's figures from the last ``history`` steps' messages and, as the reference, positions."""
    return {
        "messages": decode(rec, with_history(rec.features, rec.episode, history), seed),
        "positions": decode(rec, with_history(rec.positions, rec.episode, history), seed),
    }


def describe(run: Path) -> str:
    """``spec/variant/point/seedS`` of a sweep run directory (its last four path parts)."""
    return "/".join(Path(run).parts[-4:])


def cell(share: float) -> str:
    """A share to two decimals, or a dash where the target is no cell (a fire's centroid)."""
    return "—" if np.isnan(share) else f"{share:.2f}"


def measure(args: argparse.Namespace) -> tuple[list[dict], str]:
    """One row per source (the K-means symbols first with ``--kmeans``, then each run) and the runs' env."""
    rows: list[dict] = []
    env = ""
    for i, run in enumerate(args.runs):
        policy, cfg = load_run_policy(run)
        policy.eval()
        if env and cfg.env != env:
            raise TeamGailError(f"{run} is on {cfg.env}, the runs before it on {env}; compare one env at a time.")
        env = cfg.env
        if i == 0 and args.kmeans:
            demos = demonstrations(cfg, data_dir(run))
            if demos is None:
                raise TeamGailError(f"{run} was trained without demonstrations; --kmeans needs a run that had them.")
            kmeans = score(kmeans_record(demos, demo_spec(cfg)), args.history)
            rows.append({"source": "K-means symbols (comm-lfd's demos, teacher's steps)", **kmeans})
            print(json.dumps(rows[-1]), flush=True)
        channel = "discrete symbols" if cfg.comm_channel == "discrete" else f"{cfg.model.comm} messages"
        rec = rollout_record(policy, cfg, args.episodes, args.seed)
        rows.append({"source": f"{describe(run)} ({channel}, closed loop)", **score(rec, args.history)})
        print(json.dumps(rows[-1]), flush=True)
    return rows, env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run directories with their checkpoint.pt")
    ap.add_argument("--episodes", type=int, default=300, help="fresh episodes played per run (default 300)")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the episodes and the sampled actions")
    ap.add_argument(
        "--history", type=int, default=1, help="decode from this many last steps' messages (a receiver's memory)"
    )
    ap.add_argument("--kmeans", action="store_true", help="also score comm-lfd's K-means symbols on the demos")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = ap.parse_args()
    if args.history < 1:
        ap.error(f"--history must be at least 1 (the current step), got {args.history}")
    if args.episodes < 10:
        ap.error(f"--episodes must be at least 10 (the test split needs episodes), got {args.episodes}")
    torch.set_num_threads(1)
    try:
        rows, env = measure(args)
    except TeamGailError as err:  # a user's mistake: one line, no traceback
        raise SystemExit(f"channel_content: {err}") from None
    print(
        f"| {env}: sighted agents' messages (/ their positions) | test steps | R² | seen | R² when seen "
        "| error when seen (chance) | exact cell when seen |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        m, p = r["messages"], r["positions"]
        print(
            f"| {r['source']} | {m['test_steps']:,} | {m['r2']:.2f} / {p['r2']:.2f} | {m['seen']:.2f} | "
            f"{m['r2_seen']:.2f} / {p['r2_seen']:.2f} | {m['error_seen']:.2f} / {p['error_seen']:.2f} "
            f"({m['chance_error_seen']:.2f}) | {cell(m['exact_seen'])} / {cell(p['exact_seen'])} |"
        )
    if args.out:
        record = {"env": env, "episodes": args.episodes, "history": args.history, "rows": rows}
        write_text(args.out, json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
