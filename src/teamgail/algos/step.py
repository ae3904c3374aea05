"""One optimiser step of K population members as one program: loss → gradients → clip → Adam (optionally compiled).

The eager update of a minibatch is hundreds of tiny kernels, each paying PyTorch's dispatch
overhead, and ``loss.backward()`` + ``optimizer.step()`` cannot be captured by ``torch.compile``
as one graph. Here the gradient comes from ``torch.func.grad`` of a ``functional_call`` of the
loss module, vmapped over the K members of a population (a single run is K = 1), and the clip
and the Adam update are written on the stacked parameters — one row [P] per member, every
parameter flattened into it — so the whole step is one traceable function that
``torch.compile`` turns into one fused program (docs/performance.md).
On an accelerator (``device`` cuda) the stacked tensors live there: the step runs on it, compiled
or not, while the members' modules, optimisers and checkpoints stay on the CPU with the rollouts.

Each member keeps its own modules and its own ``torch.optim.Adam``: ``begin`` stacks their
parameters and Adam state (``exp_avg``, ``exp_avg_sq`` [K, P], ``step`` [K]), the steps update
those in place, and ``end`` writes them back. The update is written exactly as
``torch.optim.Adam`` computes it, so checkpoints keep the optimiser's ``state_dict`` format and
each optimiser's ``param_groups`` stay the single source of its rate (per member), ε and betas.
"""

from __future__ import annotations

import copy
from collections.abc import Hashable, Sequence
from contextlib import AbstractContextManager, nullcontext
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch.func import functional_call, grad, vmap
from torch.utils._pytree import TreeSpec, tree_flatten, tree_map

from teamgail.algos.compile import maybe_compile

Precision = Literal["float32", "bfloat16"]
PRECISIONS: tuple[Precision, ...] = ("float32", "bfloat16")
"""The dtypes a step's matmuls may run in (``TrainConfig.precision``)."""

_MOMENTS = ("exp_avg", "exp_avg_sq")
"""Adam's two moments, as ``torch.optim.Adam`` names them in its state."""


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


def _row(tensors: Sequence[Tensor]) -> Tensor:
    """Tensors flattened and joined into one row [P] (parameter order)."""
    return torch.cat([t.reshape(-1) for t in tensors])


def _unrow(row: Tensor, shapes: Sequence[torch.Size]) -> list[Tensor]:
    """A row [P] back into views of ``shapes`` (the inverse of ``_row``)."""
    return [x.view(shape) for x, shape in zip(row.split([shape.numel() for shape in shapes]), shapes)]


def _held(optimizer: torch.optim.Optimizer) -> set[int]:
    """The ids of the parameters an optimiser updates."""
    return {id(p) for group in optimizer.param_groups for p in group["params"]}


def clip_and_adam(
    params: Tensor,
    grads: Tensor,
    state: tuple[Tensor, Tensor, Tensor],
    lr: Tensor,
    active: Tensor,
    held: Tensor,
    hyper: dict[str, Any],
) -> Tensor:
    """Per member: clip ``grads`` [K, P] to global norm ``max_grad_norm``, one Adam step of ``params`` [K, P] in
    place where ``held`` [P] (the entries the optimiser updates); the norms [K].

    As ``nn.utils.clip_grad_norm_`` (coefficient ``max / (norm + 1e-6)``, at most 1; the norm over every
    entry, held or not) followed by ``torch.optim.Adam``: ``m ← β1 m + (1-β1) g``, ``v ← β2 v + (1-β2) g²``,
    ``p ← p - lr/(1-β1^t) · m / (√v / √(1-β2^t) + ε)``. ``state`` is (exp_avg [K, P], exp_avg_sq [K, P],
    step [K]). Members with ``active`` [K] False keep their parameters and state unchanged (a stopped or
    diverged member).
    """
    norm = torch.linalg.vector_norm(grads, dim=1)  # [K]
    coef = (hyper["max_grad_norm"] / (norm + 1e-6)).clamp(max=1.0)
    beta1, beta2 = hyper["betas"]
    exp_avg, exp_avg_sq, steps = state
    with torch.no_grad():
        t = steps + active.to(steps.dtype)  # [K]
        bias1, bias2_sqrt = 1.0 - beta1**t, (1.0 - beta2**t).sqrt()
        on = active[:, None] & held[None, :]  # [K, P]
        g = grads * coef[:, None]
        m_new = torch.lerp(exp_avg, g, 1.0 - beta1)
        v_new = exp_avg_sq * beta2 + (1.0 - beta2) * g * g
        update = (lr / bias1)[:, None] * m_new / (v_new.sqrt() / bias2_sqrt[:, None] + hyper["eps"])
        params.copy_(torch.where(on, params - update, params))
        exp_avg.copy_(torch.where(on, m_new, exp_avg))
        exp_avg_sq.copy_(torch.where(on, v_new, exp_avg_sq))
        steps.copy_(t)
    return norm


def runs_functional(compile: bool, device: str | torch.device) -> bool:
    """Whether a step runs as the functional program on stacked tensors: when compiled or off the CPU.

    Otherwise each member steps eagerly with its own autograd and ``torch.optim.Adam`` (the same arithmetic).
    """
    return compile or torch.device(device).type != "cpu"


def _structure(batch: Any) -> tuple[TreeSpec, tuple[object, ...]]:
    """A batch's structure: its pytree and, per leaf, None, a tensor, or the value itself (a Python scalar)."""
    leaves, spec = tree_flatten(batch)
    return spec, tuple(Tensor if isinstance(x, Tensor) else x for x in leaves)


class _Program:
    """A step's update function (compiled or not) and the structure of the batch it first ran on.

    A compiled program checks only its tensors' shapes, dtypes and devices before a call
    (``maybe_compile``), so a batch of another structure — a None where a tensor was, a field more, another
    Python number — could reach a program traced for the first; it is refused here instead.
    """

    def __init__(self, fn: Any) -> None:
        self.fn = fn
        self.structure: tuple[TreeSpec, tuple[object, ...]] | None = None

    def run(self, *args: Any) -> dict[str, Tensor]:
        """``fn(*args)``; the last argument is the batch."""
        structure = _structure(args[-1])
        if self.structure is None:
            self.structure = structure
        elif structure != self.structure:
            raise ValueError("this step's program was built for batches of another structure; build another step.")
        out: dict[str, Tensor] = self.fn(*args)
        return out


_PROGRAMS: dict[Hashable, _Program] = {}
"""The (compiled) update programs of steps built with a ``share`` key, by key, ``compile`` and device."""


def _program(key: Hashable | None, update: Any, compile: bool, device: str) -> _Program:
    """``update`` (compiled for ``device``, if asked), or the program already built for ``key`` there."""
    if key is None:
        return _Program(maybe_compile(update, compile, device))
    if (key, compile, device) not in _PROGRAMS:
        _PROGRAMS[key, compile, device] = _Program(maybe_compile(update, compile, device))
    return _PROGRAMS[key, compile, device]


def autocast(device: torch.device, precision: Precision) -> AbstractContextManager[object]:
    """The context a step's loss runs in: bfloat16 matmuls under ``torch.autocast`` (nothing for float32).

    On a CPU with AVX512-BF16 a bfloat16 GEMM of the medium sizes runs 4–7× faster than a float32 one
    (bench/gemm_shapes.py); elementwise work and the float32 parameters, gradients and Adam are unchanged.
    """
    if precision == "float32":
        return nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)


class PopulationStep:
    """``step(*batch, active=...) -> stats``: one in-place update of K member modules (a single run is K = 1).

    ``modules`` are the members' loss modules, equal in structure: ``module(*batch)`` returns
    ``(loss, stats)`` with ``stats`` a dict of detached tensors (scalars, or e.g. GRU states to
    carry); the batch leaves have a leading K axis, the stats get one, and the step adds
    ``grad_norm``. Each optimiser holds its member's parameters in one group (any others it holds
    are left as Adam leaves parameters without a gradient). Between ``begin()`` and ``end()`` the
    stacked tensors are the parameters (the members' modules are stale); ``compile``:
    ``torch.compile`` the step (a C++ compiler is needed; the first call compiles for a minute or more);
    ``precision``: the dtype of the loss's matmuls (``autocast``).
    """

    def __init__(
        self,
        modules: Sequence[nn.Module],
        optimizers: Sequence[torch.optim.Optimizer],
        max_grad_norm: float,
        compile: bool = False,
        device: str = "cpu",
        share: Hashable | None = None,
        precision: Precision = "float32",
    ) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}.")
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
        template, names = modules[0], self.names
        if torch.device(device).type != "cpu":  # its buffers (index tables, masks) beside the stacked parameters
            template = copy.deepcopy(template).to(device)
        # Every member's parameters are one row [P] of a [K, P] tensor (and so are Adam's moments): the
        # compiled program's inputs are a handful of tensors instead of hundreds, each of which torch.compile
        # would check on every call, and the clip and Adam are one elementwise pass over the row.
        self.shapes = shapes
        self.held = torch.cat([torch.full((s.numel(),), i in self.trainable) for i, s in enumerate(shapes)]).to(device)

        self.device, self.precision = torch.device(device), precision
        dev = self.device

        def member_loss(row: Tensor, batch: tuple[Any, ...]) -> tuple[Tensor, dict[str, Tensor]]:
            views = _unrow(row, shapes)
            with autocast(dev, precision):
                loss, stats = functional_call(template, dict(zip(names, views)), batch, tie_weights=False)
            return loss, stats

        member_grad = grad(member_loss, has_aux=True)

        def update(
            params: Tensor,
            state: tuple[Tensor, Tensor, Tensor],
            lr: Tensor,
            active: Tensor,
            held: Tensor,
            batch: tuple[Any, ...],
        ) -> dict[str, Tensor]:
            dims = tree_map(lambda x: None if x is None else 0, batch)  # None leaves (no BC batch) unbatched
            grads, stats = vmap(member_grad, in_dims=(0, dims))(params.detach(), batch)
            return {**stats, "grad_norm": clip_and_adam(params, grads, state, lr, active, held, hyper)}

        self.compile, self.modules, self.max_grad_norm = compile, list(modules), max_grad_norm
        self.functional = runs_functional(compile, self.device)
        # Steps built with one ``share`` key run one program, compiled once rather than once per instance (each
        # instance's ``update`` is a closure of its own, which ``maybe_compile`` compiles as a program of its own); the
        # key vouches that their modules compute alike, so the first one's module serves as the template of all.
        key = (share, tuple(self.names), tuple(shapes), tuple(self.trainable), str(hyper), precision)
        self._update = _program(None if share is None else key, update, compile, str(self.device))
        self._stacked: tuple[Tensor, tuple[Tensor, Tensor, Tensor]] | None = None
        self._began = False

    @property
    def size(self) -> int:
        """K, the number of members."""
        return len(self.members)

    def begin(self) -> None:
        """Stack the members' parameters and Adam state into [K, P] rows (the steps update those)."""
        self._began = True
        if not self.functional:  # eager steps update each member's own tensors in place
            return
        with torch.no_grad():
            params = torch.stack([_row(ps) for ps in self.members])
            moments: dict[str, list[Tensor]] = {key: [] for key in _MOMENTS}
            steps = []
            for opt, ps in zip(self.optimizers, self.members):
                state = {i: _adam_state(opt, ps[i]) for i in self.trainable}
                # zeros for a parameter the optimiser does not hold (not written back)
                for key, rows in moments.items():
                    rows.append(_row([state[i][key] if i in state else p.new_zeros(p.shape) for i, p in enumerate(ps)]))
                steps.append(state[self.trainable[0]]["step"])  # one group, stepped together: one count per member
            dev = self.device
            exp_avg, exp_avg_sq = (torch.stack(moments[key]).to(dev) for key in _MOMENTS)
        self._stacked = (params.to(dev), (exp_avg, exp_avg_sq, torch.stack(steps).to(dev)))

    def end(self) -> None:
        """Write the stacked parameters and Adam state back into the members' modules and optimisers."""
        assert self._began, "end() without begin()"
        self._began = False
        if self._stacked is None:
            return
        params, (exp_avg, exp_avg_sq, steps) = self._stacked
        with torch.no_grad():
            if self.device.type != "cpu":  # one transfer per tensor back to the members' CPU modules
                params, exp_avg, exp_avg_sq, steps = params.cpu(), exp_avg.cpu(), exp_avg_sq.cpu(), steps.cpu()
            for k, (opt, ps) in enumerate(zip(self.optimizers, self.members)):
                torch._foreach_copy_(list[Tensor](ps), _unrow(params[k], self.shapes))
                held = [ps[i] for i in self.trainable]
                for key, rows in zip(_MOMENTS, (exp_avg, exp_avg_sq)):
                    parts = _unrow(rows[k], self.shapes)
                    torch._foreach_copy_([opt.state[p][key] for p in held], [parts[i] for i in self.trainable])
                for p in held:
                    opt.state[p]["step"].copy_(steps[k])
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
            return self._update.run(params, state, lr, on, self.held, batch)
        dev = self.device
        batch = tree_map(lambda x: None if x is None else x.to(dev, non_blocking=True), batch)
        stats = self._update.run(params, state, lr.to(dev), on.to(dev), self.held, batch)
        return {k: v.cpu() for k, v in stats.items()}  # the stats join the CPU side (BC carries, the logs)

    def _eager(self, batch: tuple[Any, ...], on: Tensor) -> dict[str, Tensor]:
        """Without compilation: each member's gradient by plain autograd on its own module, then
        ``clip_grad_norm_`` and its own (fused) ``torch.optim.Adam`` — what the compiled program computes
        (torch.func's wrappers cost more per operation than they save when nothing is compiled)."""
        per: list[dict[str, Tensor]] = []
        for k, (module, params, opt) in enumerate(zip(self.modules, self.members, self.optimizers)):
            with autocast(self.device, self.precision):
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
