"""How the blind agents use their sixth action (capture, extinguish): how often, and how often where it counts.

.venv/bin/python studies/action_use.py RUN_DIR [RUN_DIR ...] [--episodes 200] [--out FILE.json]

A Predator-Capture-Prey capture agent ends the episode only by pressing capture on the prey's
cell; a FireCommander action agent puts a fire cell out only by pressing extinguish on it (ENVS.md
§3–4). For each run (a finished run's ``checkpoint.pt``), and first for an untrained team of the
first run's config (the networks at initialisation, seed 0: what a run starts from), the script
plays ``--episodes`` fresh episodes (sampled actions, a fixed seed) and reports, over the blind
agents' actions of those episodes:

- ``special``: the share that are the sixth action;
- ``on_target``: the share of those pressed on a target cell (the prey's, a burning one);
- ``success``: the share of episodes that terminated (the task done) before the horizon;
- ``on_target_at_end_<class>``: the share of each class's agents standing on a target (the prey's
  cell, a burning one) at the start of each episode's last step — in Predator-Capture-Prey the
  episode ends only when every agent stands on the prey (and every capture agent has captured),
  so this tells which class the failing teams miss. A capture agent's presses on the prey after it
  has captured count among its hits too (it is frozen there), so read ``hits`` with that in mind.

A team whose blind agents cannot tell where the target is can still press the action at random
and sometimes hit; one that learns to press it less without knowing better where, hits less.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from teamgail.atomic import write_text
from teamgail.envs.comm import split_actions
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env, build_policy
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.evaluate import evaluate_policy
from teamgail.experiment.replay import load_run_policy
from teamgail.nn.policy import StepOut, TeamPolicy
from teamgail.spaces import TeamSpec

SPECIAL = 5
"""The blind classes' sixth action (capture / extinguish, ENVS.md §1)."""
CELLS = {"predator": "pred", "capture": "cap", "perception": "perc", "action": "act"}
"""State key of each class's cells (flat y·N + x), per env family."""


def blind_class(spec: TeamSpec) -> str:
    """The class that has the sixth action and no vision."""
    for cls in spec.classes:
        if cls.blind and cls.n_actions > SPECIAL and cls.name in CELLS:
            return cls.name
    raise TeamGailError(f"action_use needs an env with blind capture or action agents (pcp, fc), not {spec.env_id}.")


def on_target(state: dict[str, np.ndarray], cells: np.ndarray) -> np.ndarray:
    """bool [E, K]: whether each blind agent at ``cells`` [E, K] stands on the prey's cell or a burning one."""
    if "prey" in state:
        return cells == state["prey"][:, None]
    burning = state["burning"].reshape(len(cells), -1)
    return np.take_along_axis(burning, cells, axis=1)


@torch.no_grad()
def action_use(policy: TeamPolicy, cfg: TrainConfig, episodes: int, seed: int, copies: int = 50) -> dict[str, float]:
    """Play ``episodes`` episodes (each copy its share) and count the blind agents' sixth actions."""
    env = build_env(cfg, min(copies, episodes), seed)
    name = blind_class(env.spec)
    sl = env.spec.class_slices[name]
    counts = {"actions": 0, "special": 0, "on_target": 0}
    classes = [c.name for c in env.spec.classes if c.name in CELLS]
    at_end: dict[int, np.ndarray] = {}  # episode -> share of each class on a target, at its latest step

    def record(obs: dict, actions: np.ndarray, out: StepOut, episode: np.ndarray, rows: np.ndarray) -> None:
        moves = split_actions(actions)[0] if cfg.comm_channel == "discrete" else actions
        pressed = moves[rows][:, sl] == SPECIAL  # [R, K]
        on = {c: on_target(env.state, env.state[CELLS[c]]) for c in classes}  # the state the actions are taken in
        counts["actions"] += pressed.size
        counts["special"] += int(pressed.sum())
        counts["on_target"] += int((pressed & on[name][rows]).sum())
        shares = np.stack([on[c].mean(1) for c in classes], 1)  # [E, classes]
        at_end.update({int(episode[r]): shares[r] for r in rows})

    stats = evaluate_policy(policy, env, episodes, seed, record=record)
    return {
        "episodes": stats.episodes,
        "mean_steps": stats.mean,
        "success": stats.success_rate,
        "special": counts["special"] / counts["actions"],
        "on_target": counts["on_target"] / max(counts["special"], 1),
        "presses_on_target_per_episode": counts["on_target"] / stats.episodes,
        # Before each episode's last action: where the team stood when it finished or ran out of time.
        **{f"on_target_at_end_{c}": float(v) for c, v in zip(classes, np.mean(list(at_end.values()), 0))},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run directories with their checkpoint.pt")
    ap.add_argument("--episodes", type=int, default=200, help="fresh episodes played per team (default 200)")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the episodes and the sampled actions")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    torch.set_num_threads(1)
    rows: list[dict] = []
    try:
        for i, run in enumerate(args.runs):
            policy, cfg = load_run_policy(run)
            if i == 0:  # what every run of this config starts from
                fresh = build_policy(cfg, build_env(cfg, 1, 0), torch.Generator().manual_seed(0))
                rows.append(
                    {"team": f"untrained ({cfg.env}, {cfg.method})", **action_use(fresh, cfg, args.episodes, args.seed)}
                )
            rows.append({"team": "/".join(Path(run).parts[-4:]), **action_use(policy, cfg, args.episodes, args.seed)})
    except TeamGailError as err:  # a user's mistake: one line, no traceback
        raise SystemExit(f"action_use: {err}") from None
    ends = [k for k in rows[0] if k.startswith("on_target_at_end_")]
    print(
        "| team | steps/episode | success | sixth action, share of actions | of which on a target | hits per episode | "
        + " | ".join(f"{k.removeprefix('on_target_at_end_')} agents on a target at the end" for k in ends)
        + " |"
    )
    print("|---|" + "---|" * (5 + len(ends)))
    for r in rows:
        print(
            f"| {r['team']} | {r['mean_steps']:.2f} | {r['success']:.3f} | {r['special']:.3f} | {r['on_target']:.3f} "
            f"| {r['presses_on_target_per_episode']:.2f} | " + " | ".join(f"{r[k]:.2f}" for k in ends) + " |"
        )
    if args.out:
        write_text(args.out, json.dumps({"episodes": args.episodes, "seed": args.seed, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
