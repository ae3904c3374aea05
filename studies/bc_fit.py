"""How well finished runs' final policies fit their own demonstrations when fed the demonstrated inputs.

.venv/bin/python studies/bc_fit.py RUN_DIR [RUN_DIR ...] [--batches 20]

Teacher forcing: each policy unrolls over its run's demonstrations as the run saw them (for the
discrete-channel baselines, ``comm-lfd``, with the K-means messages of ``data.kmeans_comm`` in
the actions and the heard one-hots in the observations), GRU states carried along whole episodes
and zeroed at their starts, exactly like the online BC term. Prints, per agent class, the share of
demonstrated env actions that are the policy's most likely ones and, on the discrete channel, the
share of demonstrated messages. Next to it: the final policy's closed-loop steps per episode
(the 1,000-episode figure ``studies/final_evals.py`` cached, ``replay.final_eval``), so a run that fits its
demonstrations but fails when it plays shows as exactly that. Needs the run's uncommitted
``checkpoint.pt`` and its cached demonstrations (or regenerates them as the run did).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from teamgail.data.dataset import Demonstrations
from teamgail.data.samplers import segment_sampler
from teamgail.envs.comm import split_actions
from teamgail.errors import TeamGailError
from teamgail.experiment.build import run_demos
from teamgail.experiment.replay import final_eval, load_run_policy
from teamgail.experiment.run import demonstrations
from teamgail.experiment.shared import data_dir
from teamgail.nn.policy import TeamPolicy

SEGMENT, LANES = 16, 64


@torch.no_grad()
def fit(
    policy: TeamPolicy, demos: Demonstrations, discrete: bool, batches: int, seed: int = 0
) -> dict[str, torch.Tensor]:
    """Per-agent argmax accuracy [N] on ``batches`` × 64 demo segments: ``env`` and (discrete) ``message``."""
    hidden = policy.initial_state(1).shape[-1]
    sampler = segment_sampler(demos, policy.spec, SEGMENT, LANES, hidden, torch.Generator().manual_seed(seed))
    hits: dict[str, list[torch.Tensor]] = {"env": [], "message": []} if discrete else {"env": []}
    for _ in range(batches):
        seg = sampler.sample()
        out = policy.unroll(seg.obs, seg.h0, seg.starts)
        sampler.carry(out.h_last)
        pred, demo = out.logits.argmax(-1), seg.actions  # [L, B, N]
        if discrete:  # product action a_env · V + symbol
            (pred, pred_symbol), (demo, demo_symbol) = split_actions(pred), split_actions(demo)
            hits["message"].append((pred_symbol == demo_symbol).float().mean((0, 1)))
        hits["env"].append((pred == demo).float().mean((0, 1)))
    return {k: torch.stack(v).mean(0) for k, v in hits.items()}


def by_class(policy: TeamPolicy, per_agent: torch.Tensor) -> str:
    """'class: mean' over each agent class's agents, canonical order."""
    parts = [f"{name} {float(per_agent[sl].mean()):.3f}" for name, sl in policy.spec.class_slices.items()]
    return ", ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run directories with their checkpoint.pt")
    ap.add_argument("--batches", type=int, default=20, help="segment batches of 64 × 16 steps per run")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("| run | channel | env actions (argmax = demo) | messages | final policy, steps/episode |")
    print("|---|---|---|---|---|")
    for run in args.runs:
        try:
            policy, cfg = load_run_policy(run)
        except TeamGailError as err:  # e.g. trained on another machine: checkpoints are not committed
            print(f"| {run} | — | not scored: {err} | | |")
            continue
        policy.eval()
        discrete = cfg.comm_channel == "discrete"
        demos = run_demos(cfg, demonstrations(cfg, data_dir(run)))
        if demos is None:  # an env-reward run without demo_steps has nothing to fit
            print(f"| {run} | — | not scored: the run has no demonstrations | | |")
            continue
        acc = fit(policy, demos, discrete, args.batches)
        record = final_eval(run, 1000, compute=False)
        final = "—" if record is None else f"{record['mean_steps']:.2f}"
        msg = by_class(policy, acc["message"]) if discrete else "—"
        channel = "discrete" if discrete else "none" if cfg.model.comm == "none" else f"differentiable {cfg.model.comm}"
        print(f"| {run} | {channel} | {by_class(policy, acc['env'])} | {msg} | {final} |")


if __name__ == "__main__":
    main()
