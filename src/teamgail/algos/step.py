"""One optimiser step of K population members as one program: loss → gradients → clip → Adam (optionally compiled).

The eager update of a minibatch is hundreds of tiny kernels, each paying PyTorch's dispatch
overhead, and ``loss.backward()`` + ``optimizer.step()`` cannot be captured by ``torch.compile``
as one graph. Here the gradient comes from ``torch.func.grad`` of a ``functional_call`` of the
loss module, vmapped over the K members of a population (a single run is K = 1), and the clip
and the Adam update are written on the stacked parameter tensors [K, ...], so the whole step is
one traceable function that ``torch.compile`` turns into one fused program (docs/performance.md).
On an accelerator (``device`` cuda) the stacked tensors live there: the step runs on it, compiled
or not, while the members' modules, optimisers and checkpoints stay on the CPU with the rollouts.

Each member keeps its own modules and its own ``torch.optim.Adam``: ``begin`` stacks their
parameters and Adam state (``exp_avg``, ``exp_avg_sq``, ``step``) into [K, ...] tensors, the
steps update those in place, and ``end`` writes them back. The update is written exactly as
``torch.optim.Adam`` computes it, so checkpoints keep the optimiser's ``state_dict`` format and
each optimiser's ``param_groups`` stay the single source of its rate (per member), ε and betas.
"""

from __future__ import annotations

import copy
from collections.abc import Hashable, Sequence
from typing import Any

import torch
from torch import Tensor, nn
from torch.func import functional_call, grad, vmap
from torch.utils._pytree import tree_map

from teamgail.algos.compile import maybe_compile

_ADAM_KEYS = ("exp_avg", "exp_avg_sq", "step")


def stack_members(batches: Sequence[Any]) -> Any:
    """The members' batches (equal pytrees of tensors; None leaves stay None) stacked into one [K, ...] pytree."""
    if len(batches) == 1:  # a single run: views, no copies
        return tree_map(lambda x: None if x is None else x.unsqueeze(0), batches[0])
    return tree_map(lambda *xs: None if xs[0] is None else torch.stack(xs), batches[0], *batches[1:])


def member_slice(batch: Any, k: int) -> Any:
    """Member ``k``'s slice of a stacked pytree (None leaves stay None)."""
    return tree_map(lambda x: None if x is None else x[k], batch)


def _adam_state(optimizer: torch.optim.Optimizer, p: nn.Parameter) -> dict[str, Tensor]:
    """``torch.optim.Adam``'s state of ``p``, created as its lazy initialisation does."""
    state = optimizer.state[p]
    if not state:
        state["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
        state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    return state


def _held(optimizer: torch.optim.Optimizer) -> set[int]:
    """The ids of the parameters an optimiser updates."""
    return {id(p) for group in optimizer.param_groups for p in group["params"]}


def _per_member(x: Tensor, like: Tensor) -> Tensor:
    """[K] -> [K, 1, ..., 1] broadcasting over ``like`` [K, ...]."""
    return x.reshape(-1, *([1] * (like.dim() - 1)))


def clip_and_adam(
    params: Sequence[Tensor],
    grads: Sequence[Tensor],
    state: Sequence[Sequence[Tensor]],
    lr: Tensor,
    active: Tensor,
    hyper: dict[str, Any],
    all_grads: Sequence[Tensor] | None = None,
) -> Tensor:
    """Per member: clip ``grads`` [K, ...] to global norm ``max_grad_norm``, one Adam step in place; the norms [K].

    As ``nn.utils.clip_grad_norm_`` (coefficient ``max / (norm + 1e-6)``, at most 1; the norm over
    ``all_grads`` when given, e.g. including parameters the optimiser does not update) followed by
    ``torch.optim.Adam``: ``m ← β1 m + (1-β1) g``, ``v ← β2 v + (1-β2) g²``,
    ``p ← p - lr/(1-β1^t) · m / (√v / √(1-β2^t) + ε)``. Members with ``active`` False keep their
    parameters and state unchanged (a stopped or diverged member).
    """
    every = grads if all_grads is None else all_grads
    norms = torch.stack([torch.linalg.vector_norm(g.flatten(1), dim=1) for g in every], dim=1)  # [K, P]
    norm = torch.linalg.vector_norm(norms, dim=1)  # [K]
    coef = (hyper["max_grad_norm"] / (norm + 1e-6)).clamp(max=1.0)
    beta1, beta2 = hyper["betas"]
    exp_avg, exp_avg_sq, steps = state
    with torch.no_grad():
        t = steps[0] + active.to(steps[0].dtype)  # [K]: every parameter of a member has the same step count
        bias1, bias2_sqrt = 1.0 - beta1**t, (1.0 - beta2**t).sqrt()
        for p, g, m, v, s in zip(params, grads, exp_avg, exp_avg_sq, steps):
            on = _per_member(active, p)
            g = g * _per_member(coef, g)
            m_new = torch.lerp(m, g, 1.0 - beta1)
            v_new = v * beta2 + (1.0 - beta2) * g * g
            rate = _per_member(lr / bias1, p)
            update = rate * m_new / (v_new.sqrt() / _per_member(bias2_sqrt, p) + hyper["eps"])
            p.copy_(torch.where(on, p - update, p))
            m.copy_(torch.where(on, m_new, m))
            v.copy_(torch.where(on, v_new, v))
            s.copy_(t)
    return norm


def runs_functional(compile: bool, device: str | torch.device) -> bool:
    """Whether a step runs as the functional program on stacked tensors: when compiled or off the CPU.

    Otherwise each member steps eagerly with its own autograd and ``torch.optim.Adam`` (the same arithmetic).
    """
    return compile or torch.device(device).type != "cpu"


_PROGRAMS: dict[Hashable, Any] = {}
"""The (compiled) update programs of steps built with a ``share`` key, by key, ``compile`` and device."""


def _program(key: Hashable | None, update: Any, compile: bool, device: str) -> Any:
    """``update`` (compiled for ``device``, if asked), or the program already built for ``key`` there."""
    if key is None:
        return maybe_compile(update, compile, device)
    if (key, compile, device) not in _PROGRAMS:
        _PROGRAMS[key, compile, device] = maybe_compile(update, compile, device)
    return _PROGRAMS[key, compile, device]


class PopulationStep:
    """``step(*batch, active=...) -> stats``: one in-place update of K member modules (a single run is K = 1).

    ``modules`` are the members' loss modules, equal in structure: ``module(*batch)`` returns
    ``(loss, stats)`` with ``stats`` a dict of detached tensors (scalars, or e.g. GRU states to
    carry); the batch leaves have a leading K axis, the stats get one, and the step adds
    ``grad_norm``. Each optimiser holds its member's parameters in one group (any others it holds
    are left as Adam leaves parameters without a gradient). Between ``begin()`` and ``end()`` the
    stacked tensors are the parameters (the members' modules are stale); ``compile``:
    ``torch.compile`` the step (a C++ compiler is needed; the first call compiles for a minute or more).
    """

    def __init__(
        self,
        modules: Sequence[nn.Module],
        optimizers: Sequence[torch.optim.Optimizer],
        max_grad_norm: float,
        compile: bool = False,
        device: str = "cpu",
        share: Hashable | None = None,
    ) -> None:
        self.names = [n for n, _ in modules[0].named_parameters()]
        self.members = [[p for _, p in m.named_parameters()] for m in modules]
        shapes = [p.shape for p in self.members[0]]
        # Parameters the optimiser does not hold get a gradient (it counts in the clip's norm, as with
        # clip_grad_norm_ over all of them) but no update: a frozen part (studies/pretrain_probe.py).
        self.trainable = [i for i, p in enumerate(self.members[0]) if id(p) in _held(optimizers[0])]
        for mod, params, opt in zip(modules, self.members, optimizers):
            if [n for n, _ in mod.named_parameters()] != self.names or [p.shape for p in params] != shapes:
                raise ValueError("the members of a population step must have the same parameter names and shapes.")
            group = opt.param_groups[0]
            if len(opt.param_groups) != 1 or not self.trainable:
                raise ValueError("each member's optimizer needs one group holding parameters of its module.")
            if [i for i, p in enumerate(params) if id(p) in _held(opt)] != self.trainable:
                raise ValueError("the members of a population step must train the same parameters.")
            if group.get("amsgrad") or group.get("weight_decay") or group.get("maximize"):
                raise ValueError("the population step implements plain Adam (no amsgrad, weight decay or maximize).")
            if (group["betas"], group["eps"]) != (
                optimizers[0].param_groups[0]["betas"],
                optimizers[0].param_groups[0]["eps"],
            ):
                raise ValueError("the members of a population step must share Adam's betas and eps.")
        self.optimizers = list(optimizers)
        group = optimizers[0].param_groups[0]
        hyper = {"betas": group["betas"], "eps": group["eps"], "max_grad_norm": max_grad_norm}
        template, names, trainable = modules[0], self.names, self.trainable
        if torch.device(device).type != "cpu":  # its buffers (index tables, masks) beside the stacked parameters
            template = copy.deepcopy(template).to(device)

        def member_loss(flat: list[Tensor], batch: tuple[Any, ...]) -> tuple[Tensor, dict[str, Tensor]]:
            loss, stats = functional_call(template, dict(zip(names, flat)), batch, tie_weights=False)
            return loss, stats

        member_grad = grad(member_loss, has_aux=True)

        def update(
            params: list[Tensor], state: list[list[Tensor]], lr: Tensor, active: Tensor, batch: tuple[Any, ...]
        ) -> dict[str, Tensor]:
            dims = tree_map(lambda x: None if x is None else 0, batch)  # None leaves (no BC batch) unbatched
            grads, stats = vmap(member_grad, in_dims=(0, dims))([p.detach() for p in params], batch)
            held = [params[i] for i in trainable], [grads[i] for i in trainable]
            return {**stats, "grad_norm": clip_and_adam(*held, state, lr, active, hyper, all_grads=grads)}

        self.compile, self.modules, self.max_grad_norm = compile, list(modules), max_grad_norm
        self.device = torch.device(device)
        self.functional = runs_functional(compile, self.device)
        # Steps built with one ``share`` key run one program, compiled once rather than once per instance (torch.compile
        # guards on the closure, so each new instance would recompile); the key vouches that their modules compute
        # alike, so the first one's module serves as the template of all.
        key = None if share is None else (share, tuple(self.names), tuple(shapes), tuple(trainable), str(hyper))
        self._update = _program(key, update, compile, str(self.device))
        self._stacked: tuple[list[Tensor], list[list[Tensor]]] | None = None
        self._began = False

    @property
    def size(self) -> int:
        """K, the number of members."""
        return len(self.members)

    def begin(self) -> None:
        """Stack the members' parameters and Adam state into [K, ...] tensors (the steps update those)."""
        self._began = True
        if not self.functional:  # eager steps update each member's own tensors in place
            return
        dev = self.device
        with torch.no_grad():
            params = [torch.stack(ps).to(dev) for ps in zip(*self.members)]
            held = [[ps[i] for i in self.trainable] for ps in self.members]
            states = [[_adam_state(opt, p) for p in ps] for opt, ps in zip(self.optimizers, held)]
            n_held = len(self.trainable)
            state = [[torch.stack([s[i][key] for s in states]).to(dev) for i in range(n_held)] for key in _ADAM_KEYS]
        self._stacked = (params, state)

    def end(self) -> None:
        """Write the stacked parameters and Adam state back into the members' modules and optimisers."""
        assert self._began, "end() without begin()"
        self._began = False
        if self._stacked is None:
            return
        params, state = self._stacked
        with torch.no_grad():
            if self.device.type != "cpu":  # one transfer per tensor back to the members' CPU modules
                params, state = [p.cpu() for p in params], [[s.cpu() for s in group] for group in state]
            for k, (opt, ps) in enumerate(zip(self.optimizers, self.members)):
                torch._foreach_copy_(list[Tensor](ps), [p[k] for p in params])
                for key, stacked in zip(_ADAM_KEYS, state):
                    dst = [opt.state[ps[i]][key] for i in self.trainable]
                    torch._foreach_copy_(dst, [s[k] for s in stacked])
        self._stacked = None

    def __call__(self, *batch: Any, active: Tensor | None = None) -> dict[str, Tensor]:
        """One step of every member on its slice of ``batch``; a member with ``active`` [K] False is left as it is."""
        assert self._began, "call begin() first"
        on = torch.ones(self.size, dtype=torch.bool) if active is None else active
        if not self.functional:
            return self._eager(batch, on)
        assert self._stacked is not None
        params, state = self._stacked
        # The rates as a tensor: a changed ``param_groups`` rate (e.g. set by a sweep) needs no recompile.
        lr = torch.tensor([float(opt.param_groups[0]["lr"]) for opt in self.optimizers], dtype=torch.float32)
        if self.device.type == "cpu":
            return self._update(params, state, lr, on, batch)
        dev = self.device
        batch = tree_map(lambda x: None if x is None else x.to(dev, non_blocking=True), batch)
        stats = self._update(params, state, lr.to(dev), on.to(dev), batch)
        return {k: v.cpu() for k, v in stats.items()}  # the stats join the CPU side (BC carries, the logs)

    def _eager(self, batch: tuple[Any, ...], on: Tensor) -> dict[str, Tensor]:
        """Without compilation: each member's gradient by plain autograd on its own module, then
        ``clip_grad_norm_`` and its own (fused) ``torch.optim.Adam`` — what the compiled program computes
        (torch.func's wrappers cost more per operation than they save when nothing is compiled)."""
        per: list[dict[str, Tensor]] = []
        for k, (module, params, opt) in enumerate(zip(self.modules, self.members, self.optimizers)):
            loss, stats = module(*member_slice(batch, k))
            norm = torch.zeros(())
            if on[k]:
                for p in params:
                    p.grad = None
                loss.backward()
                norm = nn.utils.clip_grad_norm_(params, self.max_grad_norm, foreach=True)
                opt.step()
                for p in params:
                    p.grad = None
            per.append({**stats, "grad_norm": norm.detach()})
        return stack_members(per)
