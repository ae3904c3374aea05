"""Stepping copies of a foreign env (flatten, episode ends, auto-reset), in this process or in worker processes.

``Copies`` runs in the calling process; ``Workers`` splits the copies into contiguous chunks, one
``Copies`` per worker process, and talks to them through pipes (messages are pickled in memory
only: actions, seeds, observations, images). Errors raised in a worker come back as one
TeamGailError sentence; a dead worker is reported, and every worker is shut down on ``close``,
on garbage collection or at interpreter exit (they are daemons that ignore Ctrl-C).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import traceback
import weakref
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces

from teamgail.envs.base import Obs
from teamgail.envs.external_team import SUPPORTED, Factory, Team, build
from teamgail.errors import TeamGailError


def flattener(space: spaces.Space) -> Callable[[Any], np.ndarray]:
    """A fast equivalent of ``gymnasium.spaces.flatten(space, x)`` cast to float32 (Box and Dict of Boxes inline)."""
    if isinstance(space, spaces.Box):
        return lambda x: np.asarray(x, dtype=np.float32).reshape(-1)
    if isinstance(space, spaces.Dict):
        parts = [(k, flattener(sub)) for k, sub in space.spaces.items()]  # the space's key order, as gymnasium
        return lambda x: np.concatenate([f(x[k]) for k, f in parts])
    return lambda x: np.asarray(spaces.flatten(space, x), dtype=np.float32)


class CopiesStep(NamedTuple):
    """One step of k copies (rows in copy order); ``ExternalEnv.step`` turns it into a StepResult."""

    obs: Obs
    """``{class: [k, N_c, O_c]}`` next observations (a new episode's first one where the copy finished)."""
    reward: np.ndarray
    """float32 [k, N] rewards in canonical agent order."""
    terminated: np.ndarray
    """bool [k]: every agent was terminated."""
    truncated: np.ndarray
    """bool [k]: the episode ended otherwise (an agent truncated, or the horizon was reached)."""
    final_obs: Obs
    """``{class: [k, N_c, O_c]}`` last observations before the reset (meaningful where the copy finished)."""
    length: np.ndarray
    """int64 [k]: length of the episode that finished (0 elsewhere)."""
    frames: dict[int, np.ndarray]
    """Copy index -> image of its final state, when frames were asked for."""
    t: np.ndarray
    """int64 [k]: steps into the current episode after the step."""


class Copies:
    """k copies of the env in this process: the loop over copies, flattening, episode ends and auto-reset."""

    def __init__(self, factory: Factory, team: Team, count: int, first: Any | None = None) -> None:
        self.team, self.spec = team, team.spec
        self.envs = [first if (first is not None and i == 0) else build(factory) for i in range(count)]
        self._flatteners = [flattener(self.envs[0].observation_space(a)) for a in team.agent_names]
        # Where each class's block [N_c * O_c] lies in a copy's concatenated row of agent observations.
        widths = np.cumsum([0] + [c.count * c.obs_dim for c in self.spec.classes])
        self._blocks = {c.name: slice(int(a), int(b)) for c, a, b in zip(self.spec.classes, widths[:-1], widths[1:])}
        self.t = np.zeros(count, dtype=np.int64)
        self.rngs = [np.random.default_rng(0) for _ in range(count)]  # replaced by reset()

    def _seed(self, i: int) -> int:
        return int(self.rngs[i].integers(2**31 - 1))

    def _start(self, i: int) -> np.ndarray:
        """Reset copy i with the next seed of its stream; its observation row (``_flatten``)."""
        obs, _ = self.envs[i].reset(seed=self._seed(i))
        live = list(getattr(self.envs[i], "agents", self.team.agent_names))
        if sorted(live) != sorted(self.team.agent_names):
            raise TeamGailError(
                f"after reset the env's agents are {live}, not {list(self.team.agent_names)}; {SUPPORTED}."
            )
        self.t[i] = 0
        return self._flatten(obs)

    def _flatten(self, obs: Mapping[str, Any]) -> np.ndarray:
        """One copy's observations -> float32 [sum_i O_i], the agents' flat vectors in canonical order."""
        missing = [a for a in self.team.agent_names if a not in obs]
        if missing:
            raise TeamGailError(f"the env returned no observation for agents {missing}; {SUPPORTED}.")
        try:
            return np.concatenate([f(obs[a]) for f, a in zip(self._flatteners, self.team.agent_names)])
        except (ValueError, TypeError, KeyError, IndexError, AssertionError) as e:
            raise TeamGailError(
                f"an observation does not fit its observation space ({type(e).__name__}: {e})."
            ) from None

    def _stack(self, rows: list[np.ndarray]) -> Obs:
        """k observation rows -> ``{class: float32 [k, N_c, O_c]}``."""
        joint = np.stack(rows)
        if not np.isfinite(joint).all():
            raise TeamGailError(f"{self.spec.env_id} returned NaN/inf observations.")
        k = len(rows)
        return {c.name: joint[:, self._blocks[c.name]].reshape(k, c.count, c.obs_dim) for c in self.spec.classes}

    def reset(self, seeds: list[np.random.SeedSequence]) -> tuple[Obs, np.ndarray]:
        """Re-seed every copy's stream and start an episode in each; (obs, t [k])."""
        self.rngs = [np.random.default_rng(s) for s in seeds]
        return self._stack([self._start(i) for i in range(len(self.envs))]), self.t.copy()

    def step(self, actions: np.ndarray, keep_frames: bool) -> CopiesStep:
        """Step every copy with joint actions [k, N]; finished copies are reset (see ``ExternalEnv.step``)."""
        k, names = len(self.envs), self.team.agent_names
        rows: list[np.ndarray] = []
        finals: dict[int, np.ndarray] = {}
        frames: dict[int, np.ndarray] = {}
        reward = np.zeros((k, len(names)), np.float32)
        term, trunc, length = np.zeros(k, bool), np.zeros(k, bool), np.zeros(k, np.int64)
        for i, env in enumerate(self.envs):
            acts = {a: int(u) + s for a, u, s in zip(names, actions[i], self.team.action_starts)}
            obs, rew, te, tr, _ = env.step(acts)
            self.t[i] += 1
            missing = [a for a in names if a not in rew]
            if missing:
                raise TeamGailError(f"the env returned no reward for agents {missing}; {SUPPORTED}.")
            reward[i] = [float(rew[a]) for a in names]
            ended = [a for a in names if te.get(a, False) or tr.get(a, False)]
            if ended and len(ended) < len(names):
                raise TeamGailError(
                    f"agents {ended} finished while {[a for a in names if a not in ended]} continue; {SUPPORTED}."
                )
            live = list(getattr(env, "agents", names))
            if not ended and sorted(live) != sorted(names):
                raise TeamGailError(f"the team changed mid-episode to {live} (was {list(names)}); {SUPPORTED}.")
            flat = self._flatten(obs)
            term[i] = bool(ended) and all(te.get(a, False) for a in names)
            trunc[i] = not term[i] and (bool(ended) or self.t[i] >= self.spec.max_steps)
            if term[i] or trunc[i]:
                finals[i], length[i] = flat, self.t[i]
                if keep_frames:
                    frames[i] = self.render(i)
                flat = self._start(i)
            rows.append(flat)
        final = self._stack([finals.get(i, rows[i]) for i in range(k)])
        return CopiesStep(self._stack(rows), reward, term, trunc, final, length, frames, self.t.copy())

    def render(self, i: int) -> np.ndarray:
        """Copy i's ``render()`` image, uint8 [H, W, 3]."""
        env = self.envs[i]
        mode = getattr(env, "render_mode", None)
        img = env.render() if mode == "rgb_array" else None
        if img is None:
            raise TeamGailError(
                f"cannot draw {self.spec.env_id}: its render_mode is {mode!r}; make the factory build the env with "
                "render_mode='rgb_array'."
            )
        img = np.asarray(img)
        if img.ndim != 3 or img.shape[2] != 3:
            raise TeamGailError(f"render() of {self.spec.env_id} returned shape {list(img.shape)}, not [H, W, 3].")
        return img.astype(np.uint8, copy=False)

    def close(self) -> None:
        """Close every copy."""
        for env in self.envs:
            env.close()


def _worker(conn: Any, factory: Factory, team: Team, count: int) -> None:
    """Worker process loop: hold ``count`` copies and answer (command, args) messages until "close"."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it closes the workers
    copies = None
    try:
        copies = Copies(factory, team, count)
        conn.send(("ok", None))
        while True:
            cmd, args = conn.recv()
            if cmd == "close":
                break
            try:
                conn.send(("ok", getattr(copies, cmd)(*args)))
            except Exception as e:
                conn.send(("error", _describe(e)))
    except (EOFError, KeyboardInterrupt):
        pass  # the parent went away
    except Exception as e:
        conn.send(("error", _describe(e)))
    finally:
        if copies is not None:
            copies.close()
        conn.close()


def _describe(e: Exception) -> tuple[bool, str]:
    """(is a TeamGailError, one-line message) of an exception raised in a worker (user exceptions may not pickle)."""
    if isinstance(e, TeamGailError):
        return True, str(e)
    last = traceback.format_exception(type(e), e, e.__traceback__)[-2:-1]
    where = " ".join(last[0].split()) if last else ""
    return False, f"{type(e).__name__}: {e} ({where})"


class Workers:
    """The copies split into contiguous chunks, one per worker process, talked to through pipes."""

    def __init__(self, factory: Factory, team: Team, num_envs: int, workers: int, start_method: str) -> None:
        ctx: Any = mp.get_context(start_method)  # typeshed's BaseContext declares no Process
        self.chunks = [c for c in np.array_split(np.arange(num_envs), min(workers, num_envs)) if c.size]
        self.conns: list[Any] = []
        self.procs: list[Any] = []
        # Finalizer first: if a later start fails, the ones already running are still shut down.
        self._finalizer = weakref.finalize(self, _shutdown, self.conns, self.procs)
        for chunk in self.chunks:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, factory, team, int(chunk.size)), daemon=True)
            try:
                proc.start()
            except Exception as e:  # the factory (or the team) cannot be sent to the process
                self.close()
                raise TeamGailError(
                    f"cannot start a worker process ({type(e).__name__}: {e}); with workers the factory must be a "
                    "module-level function importable by name (not a lambda or a local function)."
                ) from None
            child.close()
            self.conns.append(parent)
            self.procs.append(proc)
        for k in range(len(self.conns)):
            self._receive(k)

    def _receive(self, k: int) -> Any:
        try:
            status, payload = self.conns[k].recv()
        except (EOFError, ConnectionError):
            self.close()
            raise TeamGailError(
                f"worker process {k} died (exit code {self.procs[k].exitcode}); with the spawn start method a script "
                "that creates workers must guard its entry point with `if __name__ == '__main__':`."
            ) from None
        if status == "error":
            self.close()
            ours, message = payload
            raise TeamGailError(message if ours else f"the env raised in worker process {k}: {message}.")
        return payload

    def _call(self, cmd: str, per_chunk: list[tuple]) -> list[Any]:
        for conn, args in zip(self.conns, per_chunk):
            conn.send((cmd, args))
        return [self._receive(k) for k in range(len(self.conns))]

    def reset(self, seeds: list[np.random.SeedSequence]) -> tuple[Obs, np.ndarray]:
        """Re-seed and reset every chunk; (obs, t [E])."""
        parts = self._call("reset", [([seeds[i] for i in c],) for c in self.chunks])
        return _cat([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def step(self, actions: np.ndarray, keep_frames: bool) -> CopiesStep:
        """Step every chunk with its rows of actions [E, N] and join the answers in copy order."""
        parts: list[CopiesStep] = self._call("step", [(actions[c], keep_frames) for c in self.chunks])
        frames = {int(c[i]): img for c, p in zip(self.chunks, parts) for i, img in p.frames.items()}
        fields = ("reward", "terminated", "truncated", "length", "t")
        arrays = {f: np.concatenate([getattr(p, f) for p in parts]) for f in fields}
        obs, final = _cat([p.obs for p in parts]), _cat([p.final_obs for p in parts])
        return CopiesStep(obs=obs, final_obs=final, frames=frames, **arrays)

    def render(self, e: int) -> np.ndarray:
        """Copy e's image, drawn in its worker."""
        k = next(k for k, c in enumerate(self.chunks) if e in c)
        self.conns[k].send(("render", (int(e - self.chunks[k][0]),)))
        return self._receive(k)

    def close(self) -> None:
        """Stop every worker (idempotent)."""
        self._finalizer()


def _shutdown(conns: list[Any], procs: list[Any]) -> None:
    for conn in conns:
        with contextlib.suppress(OSError, ValueError):  # a dead worker's pipe is already closed
            conn.send(("close", ()))
    for proc in procs:
        proc.join(timeout=5)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=1)
    for conn in conns:
        conn.close()


def _cat(parts: list[Obs]) -> Obs:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
