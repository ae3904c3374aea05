"""How much the sighted agents' messages tell about where the prey is: decoded from the messages alone.

.venv/bin/python experiments/channel_content.py RUN_DIR [RUN_DIR ...] [--episodes 300] [--kmeans]
    [--out results/channel-content-ENV.json]

The blind agents of Predator-Prey and Predator-Capture-Prey need one fact they cannot sense: the
prey's cell, static within an episode. Whatever channel a team uses, the question is whether its
messages carry that fact. For each run (a finished run's ``checkpoint.pt``) the script plays
``--episodes`` fresh episodes (sampled actions, a fixed seed) and records at every step the messages
the sighted class sends — the Discrete(26) symbol of the discrete-channel runs (``comm-lfd``,
``rl``), one-hot, or the differentiable channel's message vectors (thesis §4.2), reduced by PCA to
64 dimensions — with the episode's prey cell. ``--kmeans`` adds the symbols the ``comm-lfd``
baseline is taught (``experts.kmeans_comm``) on the first run's demonstrations, with each
terminated demo episode's prey cell read from the predators' final positions (they all stand on it).

Gradient-boosted trees (scikit-learn's HistGradientBoostingRegressor, early-stopped) regress the
prey's x and y from one step's messages (``--history K``: from the last K steps' messages, what a
receiver with memory could piece together), the episodes split 70/30 into train and test so no
episode is in both. Per source it prints, on the test steps:

- ``R²``: the share of the prey position's variance (x and y pooled) the messages explain; 0 is the
  chance decoder (always the train set's mean position), 1 a perfect one;
- ``seen``: the share of test steps by which some sighted agent has had the prey in its window,
  the most any message could know (without luck); R², the mean Manhattan error of the decoded
  position (chance's beside it) and the share of steps whose rounded decoded position is the prey's
  cell exactly, on those steps alone.

Each figure is also given decoded from the speakers' own positions instead of their messages, the
reference: predators close in on the prey, so a channel that only said where its speakers are would
score that much. A figure above the reference is what the messages say about the prey itself.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from teamgail.atomic import write_text
from teamgail.data.dataset import Demonstrations
from teamgail.envs.comm import VOCAB, split_actions
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env, demo_spec
from teamgail.experiment.replay import load_run_policy
from teamgail.experiment.run import demonstrations
from teamgail.experiment.shared import data_dir
from teamgail.nn.policy import TeamPolicy
from teamgail.spaces import TeamSpec

SPEAKER = "predator"
"""The sighted class in both envs (its observation: pos, then vision channel-major, ENVS.md §1)."""
PCA_DIMS, TRAIN_SHARE = 64, 0.7


@dataclass(frozen=True)
class Record:
    """Steps of whole episodes: what the speakers said, where the prey was, whether they had seen it."""

    features: np.ndarray
    """float32 [S, F]: the speakers' messages at each step (one-hot symbols or message vectors)."""
    label: np.ndarray
    """int64 [S]: the episode's prey cell ``y·N + x``."""
    episode: np.ndarray
    """int64 [S]: the episode each step belongs to."""
    seen: np.ndarray
    """bool [S]: some speaker has had the prey in its window at this step or before, in this episode."""
    positions: np.ndarray
    """float32 [S, 2K]: the speakers' own normalised positions (the reference: what a channel says for free)."""
    n_cells: int
    """Cells of the grid, N²."""


def sees_prey(spec: TeamSpec, obs: np.ndarray) -> np.ndarray:
    """bool [...]: the prey is in the speaker's window, from its observations ``obs`` [..., 2 + C·W² (+ heard)]."""
    if SPEAKER not in (c.name for c in spec.classes) or "prey" not in spec.cls(SPEAKER).channels:
        raise TeamGailError(
            f"channel_content needs an env whose {SPEAKER}s see a prey (pp-*, pcp-*), not {spec.env_id}."
        )
    cls = spec.cls(SPEAKER)
    w2 = cls.window**2
    start = 2 + cls.channels.index("prey") * w2
    return obs[..., start : start + w2].max(-1) > 0


def one_hot(symbols: np.ndarray, vocab: int = VOCAB) -> np.ndarray:
    """float32 [..., K·V]: the one-hot of int symbols [..., K], concatenated over the last axis."""
    return (symbols[..., None] == np.arange(vocab)).astype(np.float32).reshape(*symbols.shape[:-1], -1)


@torch.no_grad()
def rollout_record(policy: TeamPolicy, cfg: object, episodes: int, seed: int, copies: int = 50) -> Record:
    """Play ``episodes`` fresh episodes with ``policy`` (sampled actions) and record every step's messages."""
    env = build_env(cfg, min(copies, episodes), seed)
    spec, sl = env.spec, policy.spec.class_slices[SPEAKER]
    discrete = cfg.comm_channel == "discrete"
    gen = torch.Generator().manual_seed(seed)
    obs = env.reset(seed)
    e = env.num_envs
    h, starts = policy.initial_state(e), torch.ones(e, dtype=torch.bool)
    seen, ep_id, next_id = np.zeros(e, bool), np.arange(e), e
    steps: list[tuple[np.ndarray, ...]] = []
    finished: list[int] = []
    while len(finished) < episodes:
        seen |= sees_prey(spec, obs[SPEAKER]).any(-1)
        prey = env.state["prey"].copy()  # flat cell y·N + x (a discrete-comm wrapper shares the env's state)
        out = policy.step({k: torch.from_numpy(v) for k, v in obs.items()}, h, starts)
        probs = torch.softmax(out.logits, -1).reshape(-1, out.logits.shape[-1])
        actions = torch.multinomial(probs, 1, generator=gen).reshape(out.logits.shape[:-1]).numpy()
        feats = one_hot(split_actions(actions[:, sl])[1]) if discrete else out.messages[:, sl].reshape(e, -1).numpy()
        pos = obs[SPEAKER][..., :2].reshape(e, -1)
        steps.append((feats.astype(np.float32), prey, ep_id.copy(), seen.copy(), pos))
        res = env.step(actions)
        obs, h, starts = res.obs, out.h, torch.zeros(e, dtype=torch.bool)
        for i in res.done_idx:
            finished.append(int(ep_id[i]))
            ep_id[i], next_id = next_id, next_id + 1
            seen[i], starts[i] = False, True
    keep = set(finished[:episodes])  # whole episodes only, the first ``episodes`` to finish
    feats, label, episode, seen_all, pos = (np.concatenate(x) for x in zip(*steps))
    rows = np.flatnonzero(np.isin(episode, list(keep)))
    rows = rows[np.argsort(episode[rows], kind="stable")]  # episode by episode, each in time order
    return Record(
        feats[rows], label[rows].astype(np.int64), episode[rows], seen_all[rows], pos[rows], spec.grid_size**2
    )


def kmeans_record(demos: Demonstrations, spec: TeamSpec) -> Record:
    """The K-means symbols ``comm-lfd`` is taught, on the terminated demo episodes (prey cell from final positions)."""
    from teamgail.experts.kmeans_comm import cluster_messages  # lazy: imports scikit-learn

    m = demos.meta
    cols = [i for i, c in enumerate(m.agent_classes) if c == SPEAKER]
    size = spec.grid_size
    final = np.stack([demos.final_obs[m.agent_ids[i]][:, :2] for i in cols], 1)  # [episodes, K, 2]
    xy = np.rint((final + 1) / 2 * (size - 1)).astype(np.int64)
    cells = xy[..., 1] * size + xy[..., 0]  # [episodes, K]
    ends = demos.episode_starts + demos.episode_lengths - 1
    ok = demos.terminated[ends] & (cells == cells[:, :1]).all(1)  # all predators on one cell: the prey's
    episode = np.repeat(np.arange(len(demos.episode_starts)), demos.episode_lengths)
    sighted = np.stack([sees_prey(spec, demos.obs[m.agent_ids[i]]) for i in cols], 1).any(1)
    seen = np.zeros_like(sighted)
    for start, length in zip(demos.episode_starts, demos.episode_lengths):
        seen[start : start + length] = np.maximum.accumulate(sighted[start : start + length])
    feats = one_hot(cluster_messages(demos)[:, cols])
    pos = np.concatenate([demos.obs[m.agent_ids[i]][:, :2] for i in cols], 1)
    mask = ok[episode]
    return Record(feats[mask], cells[episode, 0][mask], episode[mask], seen[mask], pos[mask], size * size)


def with_history(features: np.ndarray, episode: np.ndarray, k: int) -> np.ndarray:
    """[S, k·F]: each step's features and those of its k-1 previous steps in the same episode (zeros before it)."""
    out = [features]
    for lag in range(1, k):
        shifted = np.zeros_like(features)
        shifted[lag:] = features[:-lag]
        shifted[np.flatnonzero(np.r_[np.ones(lag, bool), episode[lag:] != episode[:-lag]])] = 0.0
        out.append(shifted)
    return np.concatenate(out, 1)


def fit_decoder(x: np.ndarray, xy: np.ndarray, seed: int) -> list[object]:
    """Gradient-boosted regressors of the prey's x and y [S, 2] from features ``x`` [S, F] (wide vectors: PCA first)."""
    from sklearn.decomposition import PCA
    from sklearn.ensemble import HistGradientBoostingRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    one_hot_input = bool(np.isin(x, (0.0, 1.0)).all())
    reduce = [StandardScaler(), PCA(PCA_DIMS, random_state=seed)] if x.shape[1] > PCA_DIMS and not one_hot_input else []
    # Early stopping on a held-out 10 % keeps the trees from learning episodes by heart (one label per episode).
    return [
        make_pipeline(*reduce, HistGradientBoostingRegressor(early_stopping=True, random_state=seed)).fit(x, xy[:, k])
        for k in range(2)
    ]


def decode(rec: Record, features: np.ndarray, seed: int = 0) -> dict[str, float]:
    """Fit the decoder from ``features`` [S, F] on 70 % of the episodes, score it on the rest (see the module doc)."""
    eps = np.unique(rec.episode)
    train = np.isin(rec.episode, np.random.default_rng(seed).permutation(eps)[: round(TRAIN_SHARE * len(eps))])
    test = ~train
    size = round(np.sqrt(rec.n_cells))
    xy = np.stack([rec.label % size, rec.label // size], 1).astype(np.float64)  # cell y·N + x -> (x, y)
    models = fit_decoder(features[train], xy[train], seed)
    pred = np.stack([m.predict(features[test]) for m in models], 1)
    truth, seen = xy[test], rec.seen[test]
    mean = xy[train].mean(0)  # the chance decoder: the train set's mean prey position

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
        "exact_seen": float((np.clip(np.rint(pred[seen]), 0, size - 1) == truth[seen]).all(1).mean()),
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
    rows: list[dict] = []
    envs: set[str] = set()
    for i, run in enumerate(args.runs):
        policy, cfg = load_run_policy(run)
        policy.eval()
        envs.add(cfg.env)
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
    if len(envs) > 1:
        raise TeamGailError(f"the runs are on different envs ({', '.join(sorted(envs))}); compare one env at a time.")
    print(
        "| sighted agents' messages (/ their positions) | test steps | R² | seen | R² when seen "
        "| error when seen (chance) | exact cell when seen |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        m, p = r["messages"], r["positions"]
        print(
            f"| {r['source']} | {m['test_steps']:,} | {m['r2']:.2f} / {p['r2']:.2f} | {m['seen']:.2f} | "
            f"{m['r2_seen']:.2f} / {p['r2_seen']:.2f} | {m['error_seen']:.2f} / {p['error_seen']:.2f} "
            f"({m['chance_error_seen']:.2f}) | {m['exact_seen']:.2f} / {p['exact_seen']:.2f} |"
        )
    if args.out:
        record = {"env": envs.pop(), "episodes": args.episodes, "history": args.history, "rows": rows}
        write_text(args.out, json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
