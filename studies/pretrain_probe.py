"""What the first PPO iterations do to a BC-pretrained team (Fig. 6's `bc-pretrain` arm), variant by variant.

.venv/bin/python studies/pretrain_probe.py [--env pcp-10x10] [--method ours] [--iterations 2]
    [--out results/pretrain-probe.json]

Pretrains the thesis method (or ``--method``: a baseline, to see what BC alone gives it) once
(``--imitation.bc pretrain``: 10 offline BC epochs, thesis §4.4), evaluates it, then from that same
state (restored from ``run_state``, so every variant starts from identical networks, optimiser
moments, env copies and generators) runs ``--iterations`` online iterations under each variant and
evaluates again:

- ``frozen``: Adam lr 0 — rollouts, discriminator and normaliser run, no network moves (checks that
  nothing but the updates changes the policy);
- ``critic-only``: the policy's parameters left out of the optimiser;
- ``thesis``: the run as configured (policy lr 10^-3, Appendix A);
- ``lr-1e-4``: the same with the online Adam lr lowered to 1e-4 after pretraining;
- ``shared-adam``: pretrained with the online optimiser itself, so PPO's first steps start from BC's
  Adam moments instead of a fresh Adam's sign-like first steps;
- ``fused-pretrain``: pretrained with a fresh Adam as usual but its fused kernel (the online
  optimiser's), which tells ``shared-adam``'s effect apart from the kernel's rounding.

The pretraining variants record their BC loss per epoch next to the standard pretraining's.

Every evaluation uses the same fresh episodes (the run's iteration-0 evaluation seed), so the
figures differ only by the policy. Prints one line per variant and writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, get_args

import torch

from teamgail.algos.bc import bc_pretrain
from teamgail.algos.trainer import train_iteration
from teamgail.atomic import write_text
from teamgail.experiment.build import build_run
from teamgail.experiment.checkpoint import run_state
from teamgail.experiment.config import ImitationConfig, Method, TrainConfig, resolve
from teamgail.experiment.run import demonstrations, evaluate, pretrain_lr, setup_run

VARIANTS = ("frozen", "critic-only", "thesis", "lr-1e-4", "shared-adam", "fused-pretrain")
PRETRAINING = ("shared-adam", "fused-pretrain")
"""The variants that pretrain anew instead of starting from the shared pretrained state."""
ONLINE_LR = {"frozen": 0.0, "lr-1e-4": 1e-4}
"""The variants that only change the online Adam's rate after pretraining."""
LOGGED = ("mean_episode_length", "episodes", "approx_kl", "clip_frac", "entropy", "value_loss")


def probe_config(env: str, eval_episodes: int, method: Method = "ours", **overrides: Any) -> TrainConfig:
    """``method`` (the thesis method by default) with bc pretrain on ``env`` (its preset), resolved."""
    imitation = ImitationConfig(bc="pretrain", **overrides.pop("imitation", {}))
    return resolve(TrainConfig(env=env, method=method, eval_episodes=eval_episodes, imitation=imitation, **overrides))


def _iterate(cfg: TrainConfig, learner: Any, imitation: Any, iterations: int) -> dict[str, Any]:
    """``iterations`` online iterations, then the iteration-0 evaluation; their logged stats."""
    hooks = imitation.hooks()
    rows = []
    for _ in range(iterations):
        stats = train_iteration(learner, **hooks)
        rows.append({k: float(stats[k]) for k in LOGGED})
    return {"iterations": rows, "eval": evaluate(cfg, learner, 0)}


def run_variant(cfg: TrainConfig, run_dir: Path, state: dict[str, Any], name: str, iterations: int) -> dict[str, Any]:
    """One variant from the pretrained ``state`` (the ``PRETRAINING`` ones pretrain anew, same seeds)."""
    if name in PRETRAINING:
        learner, imitation = build_run(cfg, demonstrations(cfg, run_dir))
        assert imitation is not None and imitation.bc is not None
        policy_params = list(learner.policy.parameters())
        lr = pretrain_lr(cfg)
        # shared-adam: the online Adam at its own rate (ppo.lr); fused-pretrain: a fresh fused Adam at
        # setup_run's rate and eps. bc_pretrain's lr argument is unused when optimizer= is given.
        opt = learner.optimizer
        if name == "fused-pretrain":
            opt = torch.optim.Adam(policy_params, lr=lr, eps=cfg.ppo.adam_eps, fused=True)
        losses = bc_pretrain(
            learner.policy, imitation.bc, cfg.imitation.pretrain_epochs, lr, cfg.ppo.max_grad_norm,
            optimizer=opt, params=policy_params,
        )  # fmt: skip
        pretrained = evaluate(cfg, learner, 0)
        out = _iterate(cfg, learner, imitation, iterations)
        return {"bc_loss_per_epoch": losses, "pretrained_eval": pretrained, **out}
    learner, imitation = setup_run(cfg, run_dir, state=state)
    assert imitation is not None
    groups = learner.optimizer.param_groups
    if name in ONLINE_LR:
        for group in groups:
            group["lr"] = ONLINE_LR[name]
    elif name == "critic-only":
        policy_ids = {id(p) for p in learner.policy.parameters()}
        for group in groups:
            group["params"] = [p for p in group["params"] if id(p) not in policy_ids]
    elif name != "thesis":
        raise ValueError(f"unknown variant {name!r}; pick from {', '.join(VARIANTS)}.")
    return _iterate(cfg, learner, imitation, iterations)


def probe(cfg: TrainConfig, run_dir: Path, variants: list[str], iterations: int) -> dict[str, Any]:
    """Pretrain once, evaluate, then every variant from that state."""
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    learner, imitation = setup_run(cfg, run_dir)
    result: dict[str, Any] = {
        "env": cfg.env,
        "method": cfg.method,
        "ppo_lr": cfg.ppo.lr,
        "eval_episodes": cfg.eval_episodes,
        "pretrain_seconds": time.perf_counter() - t0,
        "bc_loss_per_epoch": json.loads((run_dir / "pretrain.json").read_text())["bc_loss_per_epoch"],
        "pretrained_eval": evaluate(cfg, learner, 0),
        "variants": {},
    }
    print(f"pretrained: {result['pretrained_eval']['eval_mean_steps']:.2f} steps per episode", flush=True)
    state = run_state(learner, imitation)
    for name in variants:
        out = run_variant(cfg, run_dir, state, name, iterations)
        result["variants"][name] = out
        kls = ", ".join(f"{r['approx_kl']:.3f}" for r in out["iterations"])
        steps = out["eval"]["eval_mean_steps"]
        if "pretrained_eval" in out:
            print(f"{name}: pretrained {out['pretrained_eval']['eval_mean_steps']:.2f} steps per episode", flush=True)
        print(f"{name}: {steps:.2f} steps per episode after {iterations} (KL {kls})", flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="pcp-10x10")
    methods = get_args(Method)
    parser.add_argument("--method", default="ours", choices=methods, help="a baseline: what BC alone gives it")
    parser.add_argument("--iterations", type=int, default=2, help="online iterations per variant")
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--work", type=Path, default=Path("runs/pretrain-probe"), help="scratch run directory")
    parser.add_argument("--out", type=Path, default=Path("results/pretrain-probe.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    result = probe(probe_config(args.env, args.eval_episodes, args.method), args.work, args.variants, args.iterations)
    write_text(args.out, json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
