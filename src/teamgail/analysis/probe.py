"""What the messages say: linear probes decoding env facts from a team's messages, and the message strips of a GIF.

``rollout_record`` plays fresh episodes and records, at every step, the messages the sighted
class sends (the differentiable channel's vectors, or the discrete channel's symbols one-hot)
with what the env knew: where the target is (the prey's cell, the fire's centroid), where the
speakers stand, and how many steps ago a speaker last saw the target. ``probe`` fits a ridge
regression from one step's messages to each fact on 70 % of the episodes and scores R² on the
others (no episode in both), beside a control whose messages are shuffled across steps (the R²
a probe gets from the fact's marginal alone, ≈ 0). ``teamgail probe RUN_DIR`` prints the table
and writes a bar plot; studies/channel_content.py fits non-linear decoders on the same records.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from teamgail.envs.comm import VOCAB, split_actions
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.evaluate import evaluate_policy
from teamgail.nn.channel import ChannelConfig
from teamgail.nn.policy import StepOut, TeamPolicy
from teamgail.spaces import TeamSpec

TARGETS = ("prey", "fire")
"""Vision channels that mark what the blind agents must reach (ENVS.md §2–4)."""
TRAIN_SHARE = 0.7
"""Share of the episodes the decoders are fitted on; the others are the held-out test set."""


@dataclass(frozen=True)
class Record:
    """Steps of whole episodes, each episode's steps contiguous and in time order: what the speakers said,
    where the target was, whether they had seen it."""

    features: np.ndarray
    """float32 [S, F]: the speakers' messages at each step (one-hot symbols or message vectors)."""
    target: np.ndarray
    """float64 [S, 2]: the target's (x, y) at each step (the prey's cell, the burning cells' centroid)."""
    episode: np.ndarray
    """int64 [S]: the episode each step belongs to."""
    seen: np.ndarray
    """bool [S]: some speaker has had the target in its window at this step or before, in this episode."""
    positions: np.ndarray
    """float32 [S, 2K]: the speakers' own normalised positions (the reference: what a channel says for free)."""
    since: np.ndarray | None = None
    """float64 [S]: steps since some speaker last had the target in its window (NaN before the first sighting)."""


def speaker(spec: TeamSpec) -> tuple[str, str]:
    """(the sighted class that sees the target, the target's vision channel) of ``spec``'s env."""
    for cls in spec.classes:
        for target in TARGETS:
            if target in cls.channels:
                return cls.name, target
    raise TeamGailError(
        f"channel_content needs an env whose sighted agents see a {' or '.join(TARGETS)} (pp, pcp, fc), "
        f"not {spec.env_id}."
    )


def sees_target(spec: TeamSpec, obs: np.ndarray) -> np.ndarray:
    """bool [...]: the target is in the speaker's window, from its observations ``obs`` [..., 2 + C·W² (+ heard)]."""
    name, target = speaker(spec)
    cls = spec.cls(name)
    w2 = cls.window**2
    start = 2 + cls.channels.index(target) * w2
    return obs[..., start : start + w2].max(-1) > 0


def target_xy(state: dict[str, np.ndarray], size: int) -> np.ndarray:
    """float64 [E, 2]: the prey's (x, y), or the centroid of the burning cells (NaN where none burns)."""
    if "prey" in state:
        cell = state["prey"]  # flat y·N + x
        return np.stack([cell % size, cell // size], 1).astype(np.float64)
    burning = state["burning"].reshape(-1, size, size).astype(np.float64)  # [E, y, x]
    count = burning.sum((1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        x = (burning.sum(1) * np.arange(size)).sum(1) / count
        y = (burning.sum(2) * np.arange(size)).sum(1) / count
    return np.stack([x, y], 1)


def one_hot(symbols: np.ndarray, vocab: int = VOCAB) -> np.ndarray:
    """float32 [..., K·V]: the one-hot of int symbols [..., K], concatenated over the last axis."""
    return (symbols[..., None] == np.arange(vocab)).astype(np.float32).reshape(*symbols.shape[:-1], -1)


@torch.no_grad()
def rollout_record(
    policy: TeamPolicy,
    cfg: TrainConfig,
    episodes: int,
    seed: int,
    copies: int = 50,
    channel: ChannelConfig | None = None,
) -> Record:
    """Play ``episodes`` fresh episodes with ``policy`` (sampled actions, over ``channel``: perfect) and record
    every step's messages."""
    env = build_env(cfg, min(copies, episodes), seed)
    spec = env.spec
    name = speaker(spec)[0]
    sl, discrete = policy.spec.class_slices[name], cfg.comm_channel == "discrete"
    steps: list[tuple[np.ndarray, ...]] = []
    seen = np.zeros(env.num_envs, bool)
    since = np.full(env.num_envs, np.nan)
    last_episode = np.full(env.num_envs, -1)

    def record(obs: dict, actions: np.ndarray, out: StepOut, episode: np.ndarray, rows: np.ndarray) -> None:
        fresh = episode != last_episode  # a new episode in that copy
        seen[fresh], since[fresh] = False, np.nan
        last_episode[:] = episode
        now = sees_target(spec, obs[name]).any(-1)
        seen[:] |= now
        since[:] = np.where(now, 0.0, since + 1.0)  # NaN + 1 stays NaN until the first sighting
        target = target_xy(env.state, spec.grid_size)  # a discrete-comm wrapper shares the env's state
        if discrete:
            feats = one_hot(split_actions(actions[:, sl])[1])
        else:
            feats = out.messages[:, sl].reshape(len(actions), -1).numpy()
        pos = obs[name][..., :2].reshape(len(actions), -1)
        steps.append((feats[rows].astype(np.float32), target[rows], episode[rows], seen[rows], pos[rows], since[rows]))

    # Each copy plays its quota of episodes: "the first M to finish" would favour short ones.
    evaluate_policy(policy, env, episodes, seed, record=record, channel=channel)
    feats, target, episode, seen_all, pos, since_all = (np.concatenate(x) for x in zip(*steps))
    rows = np.flatnonzero(np.isfinite(target).all(1))
    rows = rows[np.argsort(episode[rows], kind="stable")]  # episode by episode, each in time order
    return Record(feats[rows], target[rows], episode[rows], seen_all[rows], pos[rows], since_all[rows])


def with_history(features: np.ndarray, episode: np.ndarray, k: int) -> np.ndarray:
    """[S, k·F]: each step's features and those of its k-1 previous steps in the same episode (zeros before it)."""
    out = [features]
    for lag in range(1, k):
        shifted = np.zeros_like(features)
        shifted[lag:] = features[:-lag]
        shifted[np.flatnonzero(np.r_[np.ones(lag, bool), episode[lag:] != episode[:-lag]])] = 0.0
        out.append(shifted)
    return np.concatenate(out, 1)


def facts(rec: Record, size: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """What a probe tries to read from the messages: name -> (values [S, k], rows it is defined on bool [S]).

    ``target``: the prey's cell or the fire's centroid (x, y); ``sender``: the speakers' own cells;
    ``since sighting``: steps since a speaker last had the target in view (only after a first sighting).
    """
    everywhere = np.ones(len(rec.target), bool)
    cells = np.rint((rec.positions.astype(np.float64) + 1.0) / 2.0 * (size - 1))
    out = {"target": (rec.target, everywhere), "sender": (cells, everywhere)}
    if rec.since is not None:
        out["since sighting"] = (np.nan_to_num(rec.since)[:, None], np.isfinite(rec.since))
    return out


def split(episode: np.ndarray, seed: int) -> np.ndarray:
    """bool [S]: the steps of a random ``TRAIN_SHARE`` of the episodes (the rest are held out)."""
    eps = np.unique(episode)
    chosen = np.random.default_rng(seed).permutation(eps)[: round(TRAIN_SHARE * len(eps))]
    return np.isin(episode, chosen)


def ridge_r2(x: np.ndarray, y: np.ndarray, train: np.ndarray, shuffle: bool = False, seed: int = 0) -> float:
    """Held-out R² (outputs pooled, variance-weighted) of a ridge probe y [S, k] ~ x [S, F] fitted on ``train``.

    ``shuffle``: the control — the message rows permuted within the train and the test steps, so they
    no longer belong to their steps' facts.
    """
    from sklearn.linear_model import RidgeCV
    from sklearn.metrics import r2_score
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    test = ~train
    xtr, xte = x[train], x[test]
    if shuffle:
        rng = np.random.default_rng(seed)
        xtr, xte = xtr[rng.permutation(len(xtr))], xte[rng.permutation(len(xte))]
    model = make_pipeline(StandardScaler(), RidgeCV(alphas=np.logspace(-2, 3, 6))).fit(xtr, y[train])
    return float(r2_score(y[test], model.predict(xte), multioutput="variance_weighted"))


def probe(rec: Record, size: int, seed: int = 0) -> list[dict[str, float | str | int]]:
    """One row per fact: held-out R² from the messages and from shuffled messages (see the module doc)."""
    rows: list[dict[str, float | str | int]] = []
    for name, (y, ok) in facts(rec, size).items():
        train = split(rec.episode, seed)
        if not (ok & train).any() or not (ok & ~train).any():
            continue
        x, yy, tr = rec.features[ok], y[ok], train[ok]
        if not np.ptp(yy[~tr], axis=0).any():  # a constant fact (e.g. pcp-5x5's sightings: vision 0) has no R²
            rows.append({"fact": name, "test_steps": int((~tr).sum()), "r2": np.nan, "r2_shuffled": np.nan})
            continue
        rows.append(
            {
                "fact": name,
                "test_steps": int((~tr).sum()),
                "r2": ridge_r2(x, yy, tr),
                "r2_shuffled": ridge_r2(x, yy, tr, shuffle=True, seed=seed),
            }
        )
    return rows


def table(rows: list[dict[str, float | str | int]], title: str) -> str:
    """The probe's rows as a Markdown table."""
    lines = [f"| {title}: fact | test steps | R² (messages) | R² (shuffled) |", "|---|---|---|---|"]
    lines += [f"| {r['fact']} | {r['test_steps']:,} | {_r2(r['r2'])} | {_r2(r['r2_shuffled'])} |" for r in rows]
    return "\n".join(lines)


def _r2(value: float | str | int) -> str:
    """R² to three decimals, or a dash where the fact is constant on the held-out steps."""
    return "—" if np.isnan(float(value)) else f"{float(value):.3f}"


def plot(rows: list[dict[str, float | str | int]], title: str, out: Path) -> Path:
    """A bar plot of the probe's R² per fact, messages against shuffled messages (PNG or SVG by suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from teamgail.atomic import atomic_path

    names = [str(r["fact"]) for r in rows]
    xs = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(rows), 3.2))
    ax.bar(xs - 0.2, [float(r["r2"]) for r in rows], 0.4, label="messages")
    ax.bar(xs + 0.2, [float(r["r2_shuffled"]) for r in rows], 0.4, label="shuffled (control)")
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(xs, names)
    ax.set_ylabel("held-out R²")
    ax.set_ylim(min(-0.1, *(float(r["r2_shuffled"]) for r in rows if np.isfinite(float(r["r2_shuffled"])))), 1.0)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".tmp" + out.suffix) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return out


def probe_run(
    run_dir: Path, episodes: int, seed: int, channel: ChannelConfig | None = None, checkpoint: str = "latest"
) -> tuple[list[dict[str, float | str | int]], str]:
    """The probe rows of a run's checkpoint, played over ``episodes`` fresh episodes, and the table's title."""
    from typing import cast

    from teamgail.experiment.replay import Which, checked_channel, load_run_policy

    policy, cfg = load_run_policy(run_dir, cast(Which, checkpoint))
    policy.eval()
    rec = rollout_record(policy, cfg, episodes, seed, channel=checked_channel(cfg, channel))
    kind = "discrete symbols" if cfg.comm_channel == "discrete" else f"{cfg.model.comm} messages"
    if len(np.unique(rec.episode)) < 4:
        raise TeamGailError(f"probe needs at least 4 recorded episodes to hold some out, got {episodes}.")
    return probe(rec, policy.spec.grid_size, seed), f"{cfg.env} {cfg.method} ({kind})"
