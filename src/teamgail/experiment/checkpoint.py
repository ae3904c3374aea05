"""Checkpoints: everything a run needs to resume exactly, written atomically and loaded without pickle code paths.

Saved with ``torch.save`` and loaded with ``torch.load(weights_only=True)``, which only rebuilds
tensors and plain containers, so a checkpoint from elsewhere can never execute code. numpy
arrays are stored as tensors and the numpy generator state as a JSON string.
"""

from __future__ import annotations

import copy
import io
import math
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from teamgail.algos.imitation import Imitation
from teamgail.algos.trainer import Learner
from teamgail.atomic import atomic_path
from teamgail.errors import TeamGailError

FORMAT = "teamgail-checkpoint"
VERSION = 1


class CheckpointError(TeamGailError):
    """A checkpoint is missing, corrupt, from an unknown version or for another run."""


def learner_state(learner: Learner) -> dict[str, Any]:
    """The learner's full mutable state (``Learner.state_dict``) in the checkpoint format."""
    return {"format": FORMAT, "version": VERSION, **learner.state_dict()}


def restore_learner(learner: Learner, state: dict[str, Any]) -> None:
    """Check ``learner_state`` output against a freshly built learner of the same config, then load it."""
    try:
        _same_layout(state["env_state"], learner.env.state, "env_state")
        _same_layout(state["carry_obs"], learner.carry.obs, "carry_obs")
        carry = {"carry_h": learner.carry.h, "carry_starts": learner.carry.starts}
        _same_layout({k: state[k] for k in carry}, carry, "carry")
        if learner.carry.messages is not None:  # a delay-1 channel's messages in flight
            saved = {"carry_messages": state.get("carry_messages")}
            _same_layout(saved, {"carry_messages": learner.carry.messages}, "carry")
        optimizer = _fresh_groups(learner.optimizer, state["optimizer"], "optimizer")
        learner.load_state_dict({**state, "optimizer": optimizer})
        _check_adam_state(learner.optimizer, "optimizer")
    except (KeyError, RuntimeError, ValueError, TypeError, AttributeError, IndexError, OverflowError) as err:
        raise CheckpointError(f"checkpoint does not match this run's config ({_brief(err)}).") from None


def best_state(learner: Learner, eval_mean_steps: float, eval_mean_return: float = math.nan) -> dict[str, Any]:
    """``best.pt``: the policy alone at its best logged evaluation, with where and how well it scored.

    Policy weights only (no critic, optimiser or generators): it is for evaluating and rendering,
    not for resuming, and a run that collapses late (a GAIL discriminator that suddenly separates)
    keeps the team it had before.
    """
    return {
        "format": FORMAT,
        "version": VERSION,
        "kind": "best",
        "iteration": learner.iteration,
        "env_steps": learner.env_steps,
        "eval_mean_steps": float(eval_mean_steps),
        "eval_mean_return": float(eval_mean_return),
        # copies, not the live tensors: the run keeps this state in memory until its next checkpoint
        "policy": {k: v.detach().clone() for k, v in learner.policy.state_dict().items()},
    }


def run_state(learner: Learner, imitation: Imitation | None, best: dict[str, Any] | None = None) -> dict[str, Any]:
    """``learner_state`` plus, for imitation runs, the discriminator, its optimiser, reverse model and samplers.

    ``best`` (a ``best_state``) rides along, so a resume knows the best policy of the iterations it keeps
    even when the dropped ones wrote a ``best.pt`` that its own trajectory does not repeat (user envs).
    """
    state = learner_state(learner)
    if imitation is not None:
        state["imitation"] = imitation.state_dict()
    if best is not None:
        state["best"] = best
    return state


def restored_best(learner: Learner, state: dict[str, Any]) -> dict[str, Any] | None:
    """The checkpoint's ``best_state``, checked against this run's policy; None for checkpoints without one."""
    best = state.get("best")
    if best is None:
        return None
    try:
        ok = isinstance(best, dict) and best.get("kind") == "best"
        ok = ok and isinstance(best.get("iteration"), int) and 0 < best["iteration"] <= int(state["iteration"])
        ok = ok and isinstance(best.get("eval_mean_steps"), float) and math.isfinite(best["eval_mean_steps"])
        if not ok:
            raise ValueError("its best entry is not a best-policy record of an iteration it has run")
        copy.deepcopy(learner.policy).load_state_dict(best["policy"])  # strict: keys and shapes of this policy
    except (KeyError, RuntimeError, ValueError, TypeError, AttributeError) as err:
        raise CheckpointError(f"checkpoint's best policy does not match this run's config ({_brief(err)}).") from None
    return best


def restore_run(learner: Learner, imitation: Imitation | None, state: dict[str, Any]) -> None:
    """Load ``run_state`` output into a freshly built learner (and Imitation) of the same config."""
    restore_learner(learner, state)
    if imitation is None:
        if "imitation" in state:
            raise CheckpointError("checkpoint holds imitation state but this run's method has none.")
        return
    try:
        saved = state["imitation"]
        opt = imitation.trainer.optimizer
        if opt is not None and isinstance(saved, dict) and saved.get("disc_optimizer") is not None:
            saved = {**saved, "disc_optimizer": _fresh_groups(opt, saved["disc_optimizer"], "disc_optimizer")}
        imitation.load_state_dict(saved)
        if opt is not None:
            _check_adam_state(opt, "imitation.disc_optimizer")
    except (KeyError, RuntimeError, ValueError, TypeError, AttributeError, IndexError, TeamGailError) as err:
        raise CheckpointError(f"checkpoint does not match this run's imitation config ({_brief(err)}).") from None


def _same_layout(saved: Any, reference: dict[str, Any], where: str) -> None:
    """``saved`` holds tensors of exactly the keys, shapes and dtypes of this run's ``reference`` arrays."""
    if not isinstance(saved, dict) or saved.keys() != reference.keys():
        raise CheckpointError(f"checkpoint {where} does not match this run's config (its keys differ).")
    for key, ref in reference.items():
        ref = ref if isinstance(ref, torch.Tensor) else torch.from_numpy(np.asarray(ref))
        value = saved[key]
        if not isinstance(value, torch.Tensor) or value.shape != ref.shape or value.dtype != ref.dtype:
            got = f"{tuple(value.shape)} {value.dtype}" if isinstance(value, torch.Tensor) else type(value).__name__
            raise CheckpointError(
                f"checkpoint {where}[{key!r}] is {got}, this run needs {tuple(ref.shape)} {ref.dtype}."
            )


def _fresh_groups(optimizer: torch.optim.Optimizer, saved: Any, where: str) -> dict[str, Any]:
    """The saved optimiser state with this run's own param_groups (hyperparameters come from the config).

    The saved groups must list the same parameters, so the state's parameter indices mean the same
    tensors; a saved group with a missing or mistyped hyperparameter would only fail at the next step.
    """
    groups = optimizer.state_dict()["param_groups"]
    ok = (
        isinstance(saved, dict) and isinstance(saved.get("state"), dict) and isinstance(saved.get("param_groups"), list)
    )
    ok = ok and len(saved["param_groups"]) == len(groups)
    ok = ok and all(
        isinstance(s, dict) and s.get("params") == g["params"] for s, g in zip(saved["param_groups"], groups)
    )
    if not ok:
        raise CheckpointError(f"checkpoint {where} does not hold an optimiser over this run's parameters.")
    return {"state": saved["state"], "param_groups": groups}


def _check_adam_state(optimizer: torch.optim.Optimizer, where: str) -> None:
    """Every loaded Adam moment matches its parameter: the fused kernel writes them in place unchecked, and a
    moment of the wrong shape corrupts memory (found by tests/reliability/test_fuzz.py)."""
    for group in optimizer.param_groups:
        for p in group["params"]:
            state = optimizer.state.get(p, {})
            if not isinstance(state, dict):  # e.g. a list: Adam would index it by name at the next step
                raise CheckpointError(f"checkpoint {where} state does not match the parameters of this run's config.")
            if not state:
                continue  # a parameter without state starts fresh, as Adam does on its first step
            moments = [state.get(k) for k in ("exp_avg", "exp_avg_sq")]
            step = state.get("step")
            ok = isinstance(step, torch.Tensor) and step.numel() == 1 and step.dtype.is_floating_point
            ok = ok and all(isinstance(m, torch.Tensor) and m.shape == p.shape and m.dtype == p.dtype for m in moments)
            if not ok:
                raise CheckpointError(f"checkpoint {where} state does not match the parameters of this run's config.")


def _brief(err: Exception) -> str:
    """An exception as one short line (torch's state-dict errors list every key over many lines)."""
    text = " ".join(f"{type(err).__name__}: {err}".split())
    return text if len(text) <= 240 else text[:237] + "..."


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write atomically: a temporary file in the same directory, fsync, then rename over ``path``.

    The state is serialised in memory first and written by Python, so a full disk or a permission
    problem raises ``OSError`` with its errno (torch's own file writer reports it as a bare RuntimeError).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(state, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getbuffer())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; CheckpointError names the problem otherwise."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist.")
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a directory, not a file.")
    try:
        data = path.read_bytes()  # read once: the bytes checked below are the bytes loaded
    except OSError as err:
        raise CheckpointError(f"cannot read checkpoint {path} ({err.strerror or err}).") from None
    problem = _archive_problem(data)
    if problem is not None:
        raise CheckpointError(f"cannot load checkpoint {path}: {problem}.")
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickle protocols before refusing them
            warnings.simplefilter("ignore")
            state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for corrupt/unsafe files; all mean "unusable"
        reason = "it holds objects that are not plain tensors (refused unsafe content)"
        if "weights_only" not in str(err) and "Unsupported" not in str(err):
            reason = f"it is corrupt or truncated ({type(err).__name__})"
        raise CheckpointError(f"cannot load checkpoint {path}: {reason}.") from None
    if not isinstance(state, dict) or not isinstance(state.get("format"), str) or state["format"] != FORMAT:
        raise CheckpointError(f"{path} is not a teamgail checkpoint.")
    version = state.get("version")
    if type(version) is not int or version != VERSION:
        shown = version if type(version) is int else type(version).__name__
        raise CheckpointError(f"checkpoint {path} has version {shown}; this teamgail reads {VERSION}.")
    return state


def _archive_problem(data: bytes) -> str | None:
    """Why ``data`` is not an intact torch zip archive, or None.

    torch.load does not verify the CRC-32 that the zip format stores for every record, so a
    flipped bit in a weight would load silently; ``testzip`` checks them all (milliseconds per MB).
    torch writes records uncompressed; a compressed record means a file from elsewhere (and could be a zip bomb).
    """
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            if any(info.compress_type != zipfile.ZIP_STORED for info in archive.infolist()):
                return "it holds compressed records, so it was not written by torch.save"
            bad = archive.testzip()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, ValueError, NotImplementedError, OSError):
        return "it is corrupt or truncated (not a complete zip archive)"
    except RuntimeError:  # zipfile's answer to a record flagged as encrypted (found by test_fuzz.py)
        return "it holds encrypted records, so it was not written by torch.save"
    if bad is not None:
        return f"record {bad!r} fails its CRC check, so the file is corrupt"
    return None
