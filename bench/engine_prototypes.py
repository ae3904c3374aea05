"""Prototype benchmark: one recurrent-PPO minibatch update at the easy size under candidate engines, one thread.

Run: ``.venv/bin/python bench/engine_prototypes.py [--repeats 200] [--engines eager compiled jax]``.

The update is the thesis' easy one (pp-5x5: 3 predators sharing one class net, obs 5, 5 actions;
GRU 64, concat comm, centralised critic 64-64, B 8 segments × L 8 steps; clipped surrogate +
0.5·MSE value loss, global-norm clip 5, Adam). Each engine runs the same arithmetic:

- ``eager``: the project's own ``ppo_loss`` + ``backward`` + grad clip + fused Adam;
- ``compiled``: ``torch.compile`` of one functional step (``torch.func.grad_and_value`` of the same
  loss through ``functional_call``, the clip and Adam written on the parameter dict) — forward,
  backward and optimiser in one graph;
- ``jax``: the same update written in JAX, ``jax.jit`` of grad + clip + Adam (optax-free, so the
  numbers do not depend on optax's tree plumbing), and ``jax-scan``: the 64 minibatch updates of one
  epoch as one jitted ``lax.scan``, per update.

It prints the median milliseconds per update (after warm-up) and the compile time of each engine.
JAX is optional: ``pip install jax`` to time it; it is skipped with a line when absent.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import numpy as np
import torch

from teamgail.algos.ppo import Minibatch, PPOConfig, ppo_loss
from teamgail.envs.registry import make_env
from teamgail.nn import CentralCritic, TeamPolicy

L, B, H = 8, 8, 64


def _minibatch(n: int, obs_dim: int, n_actions: int, seed: int = 0) -> Minibatch:
    """A random easy-size minibatch: obs [L, B, N, O], actions/old_logp/adv/returns [L, B, N]."""
    g = torch.Generator().manual_seed(seed)
    return Minibatch(
        obs={"predator": torch.rand(L, B, n, obs_dim, generator=g)},
        actions=torch.randint(0, n_actions, (L, B, n), generator=g),
        old_logp=torch.full((L, B, n), -1.6),
        advantages=torch.randn(L, B, n, generator=g),
        returns=torch.randn(L, B, n, generator=g),
        starts=torch.rand(L, B, generator=g) < 0.1,
        h0=torch.randn(B, n, H, generator=g) * 0.1,
        segments=torch.arange(B),
    )


def _time(step: Callable[[], object], repeats: int, warmup: int = 5) -> tuple[float, float]:
    """(seconds of the first call incl. compilation, median ms per call after ``warmup`` calls)."""
    t0 = time.perf_counter()
    step()
    first = time.perf_counter() - t0
    for _ in range(warmup):
        step()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        step()
        times.append(time.perf_counter() - t)
    return first, 1e3 * statistics.median(times)


def torch_engines(repeats: int, engines: list[str]) -> dict[str, tuple[float, float]]:
    """Time the eager and the compiled functional PyTorch update."""
    env = make_env("pp-5x5", 16, 0)
    gen = torch.Generator().manual_seed(0)
    policy = TeamPolicy(env.spec, H, "concat", generator=gen)
    critic = CentralCritic(env.spec, H, generator=gen)
    cfg = PPOConfig()
    mb = _minibatch(3, 5, 5)
    out: dict[str, tuple[float, float]] = {}
    if "eager" in engines:
        params = [*policy.parameters(), *critic.parameters()]
        opt = torch.optim.Adam(params, lr=1e-3, eps=1e-5, fused=True)

        def eager_step() -> None:
            loss, _, _ = ppo_loss(policy, critic, mb, cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 5.0, foreach=True)
            opt.step()

        out["eager"] = _time(eager_step, repeats)
    if "compiled" in engines:
        from torch.func import functional_call, grad_and_value

        modules = {"policy": policy, "critic": critic}
        p = {f"{m}.{k}": v.detach().clone() for m, mod in modules.items() for k, v in mod.named_parameters()}

        # The policy's forward is ``unroll`` (not ``forward``): bind it through a thin wrapper module.
        class Both(torch.nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.policy, self.critic = policy, critic

            def forward(self, m: Minibatch) -> torch.Tensor:
                loss, _, _ = ppo_loss(self.policy, self.critic, m, cfg)
                return loss

        both = Both()
        state = {k: torch.zeros_like(v) for k, v in p.items()}
        m1, m2 = dict(state), {k: torch.zeros_like(v) for k, v in p.items()}
        count = torch.zeros(())

        def f(pp: dict[str, torch.Tensor], m: Minibatch) -> torch.Tensor:
            return functional_call(both, pp, (m,))

        def step(pp, m1, m2, count, m):
            grads, loss = grad_and_value(f)(pp, m)
            norm = torch.sqrt(sum((g * g).sum() for g in grads.values()))
            scale = torch.clamp(5.0 / (norm + 1e-6), max=1.0)
            count = count + 1
            new_p, new_m1, new_m2 = {}, {}, {}
            for k, v in pp.items():
                g = grads[k] * scale
                new_m1[k] = 0.9 * m1[k] + 0.1 * g
                new_m2[k] = 0.999 * m2[k] + 0.001 * g * g
                mh = new_m1[k] / (1 - 0.9**count)
                vh = new_m2[k] / (1 - 0.999**count)
                new_p[k] = v - 1e-3 * mh / (vh.sqrt() + 1e-5)
            return new_p, new_m1, new_m2, count, loss

        compiled = torch.compile(step, dynamic=False)
        box = [p, m1, m2, count]

        def compiled_step() -> None:
            box[0], box[1], box[2], box[3], _ = compiled(box[0], box[1], box[2], box[3], mb)

        out["compiled"] = _time(compiled_step, repeats)
    return out


def jax_engines(repeats: int) -> dict[str, tuple[float, float]]:
    """Time the same update written in JAX: one jitted update, and 64 updates in one jitted scan."""
    import importlib

    jax: Any = importlib.import_module("jax")  # optional: typed as Any so the type check runs without it
    jnp: Any = importlib.import_module("jax.numpy")

    n, o, a = 3, 5, 5
    rng = np.random.default_rng(0)

    def lin(i: int, j: int) -> Any:
        bound = 1 / np.sqrt(i)
        return {"w": jnp.asarray(rng.uniform(-bound, bound, (i, j)), jnp.float32), "b": jnp.zeros(j, jnp.float32)}

    params = {
        "enc": lin(o, H),
        "gru_x": lin(H, 3 * H),
        "gru_h": lin(H, 3 * H),
        "head": lin(H + (n - 1) * H, a),
        "c1": lin(o + (n - 1) * (o + a), H),
        "c2": lin(H, H),
        "c3": lin(H, 1),
    }
    others = jnp.asarray([[j for j in range(n) if j != i] for i in range(n)])
    mb = _minibatch(n, o, a)
    batch = {
        "obs": jnp.asarray(mb.obs["predator"].numpy()),
        "actions": jnp.asarray(mb.actions.numpy()),
        "old_logp": jnp.asarray(mb.old_logp.numpy()),
        "adv": jnp.asarray(mb.advantages.numpy()),
        "ret": jnp.asarray(mb.returns.numpy()),
        "starts": jnp.asarray(mb.starts.numpy()),
        "h0": jnp.asarray(mb.h0.numpy()),
    }

    def dense(p: Any, x: Any) -> Any:
        return x @ p["w"] + p["b"]

    def gru(p: Any, x: Any, h: Any) -> Any:
        gx, gh = dense(p["gru_x"], x), dense(p["gru_h"], h)
        r = jax.nn.sigmoid(gx[..., :H] + gh[..., :H])
        z = jax.nn.sigmoid(gx[..., H : 2 * H] + gh[..., H : 2 * H])
        c = jnp.tanh(gx[..., 2 * H :] + r * gh[..., 2 * H :])
        return (1 - z) * c + z * h

    def loss_fn(p: Any, bt: Any) -> Any:
        x = jax.nn.relu(dense(p["enc"], bt["obs"]))  # [L, B, N, H]

        def body(h: Any, inp: tuple[Any, Any]) -> tuple[Any, Any]:
            xt, st = inp
            h = gru(p, xt, h * (~st)[:, None, None])
            return h, h

        _, hs = jax.lax.scan(body, bt["h0"], (x, bt["starts"]))
        z = jnp.concatenate([hs, hs[..., others, :].reshape(*hs.shape[:-2], n, -1)], -1)
        logp_all = jax.nn.log_softmax(dense(p["head"], z), -1)
        logp = jnp.take_along_axis(logp_all, bt["actions"][..., None], -1)[..., 0]
        ratio = jnp.exp(logp - bt["old_logp"])
        adv = (bt["adv"] - bt["adv"].mean((0, 1))) / (bt["adv"].std((0, 1), ddof=1) + 1e-8)
        surr = jnp.minimum(ratio * adv, jnp.clip(ratio, 0.8, 1.2) * adv)
        feat = jnp.concatenate([bt["obs"], jax.nn.one_hot(bt["actions"], a)], -1)
        cin = jnp.concatenate([bt["obs"], feat[..., others, :].reshape(*feat.shape[:-2], n, -1)], -1)
        v = dense(p["c3"], jax.nn.relu(dense(p["c2"], jax.nn.relu(dense(p["c1"], cin)))))[..., 0]
        return -surr.mean() + 0.5 * ((v - bt["ret"]) ** 2).mean()

    def update(state: Any, bt: Any) -> Any:
        p, m1, m2, t = state
        loss, g = jax.value_and_grad(loss_fn)(p, bt)
        norm = jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree_util.tree_leaves(g)))
        scale = jnp.minimum(1.0, 5.0 / (norm + 1e-6))
        t = t + 1
        m1 = jax.tree_util.tree_map(lambda m, gg: 0.9 * m + 0.1 * gg * scale, m1, g)
        m2 = jax.tree_util.tree_map(lambda m, gg: 0.999 * m + 0.001 * (gg * scale) ** 2, m2, g)
        p = jax.tree_util.tree_map(
            lambda w, a1, a2: w - 1e-3 * (a1 / (1 - 0.9**t)) / (jnp.sqrt(a2 / (1 - 0.999**t)) + 1e-5), p, m1, m2
        )
        return (p, m1, m2, t), loss

    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    state0 = (params, zeros, zeros, jnp.zeros((), jnp.float32))
    one = jax.jit(update)
    box = [state0]

    def jax_step() -> None:
        box[0], loss = one(box[0], batch)
        loss.block_until_ready()

    out = {"jax": _time(jax_step, repeats)}
    stacked = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (64, *x.shape)), batch)
    epoch = jax.jit(lambda s, bs: jax.lax.scan(update, s, bs))
    box2 = [state0]

    def jax_epoch() -> None:
        box2[0], losses = epoch(box2[0], stacked)
        losses.block_until_ready()

    first, ms = _time(jax_epoch, max(repeats // 16, 5), warmup=2)
    out["jax-scan"] = (first, ms / 64)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200, help="timed updates per engine")
    parser.add_argument("--engines", nargs="+", default=["eager", "compiled", "jax"], help="eager, compiled, jax")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = torch_engines(args.repeats, args.engines)
    if "jax" in args.engines:
        try:
            results |= jax_engines(args.repeats)
        except ImportError:
            print("jax: not installed (pip install jax), skipped")
    base = results.get("eager", (0.0, float("nan")))[1]
    for name, (first, ms) in results.items():
        print(f"{name:10s} first call {first:7.2f} s   {ms:7.3f} ms per update   eager/this {base / ms:5.2f}x")


if __name__ == "__main__":
    main()
