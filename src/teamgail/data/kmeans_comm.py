"""The comm-LFD baseline's heuristic messages: K-means symbols added to demonstrations (thesis §5.2, ENVS.md §6.4).

The demonstrations hold no communication, but the ``comm-lfd`` baseline talks through the env's
Discrete(26) comm action (``envs.comm.DiscreteComm``), so the discriminator would see different
spaces for the expert and the policy. The thesis fills the gap with a heuristic message, a K-means cluster
index of each agent's last k = 2 observations (Appendix B); the number of clusters (26), the product action
and comm-lfd's local discriminator are the reference code's choices, which the thesis does not give:

- per agent class, K-means with V = 26 clusters over ``[o_i(t), o_i(t-1)]`` (the previous encoded
  observation zero-padded at an episode start), all agents and steps of the class pooled, fixed seed;
- agent i's message at step t is its cluster index m_i(t); its demo action becomes the product
  action ``a_i(t) · V + m_i(t)`` of the wrapper;
- agent i's demo observation at step t gets the others' *previous* messages m_j(t-1), j ≠ i in
  canonical order, one-hot, appended (zeros at an episode start: nothing said yet); the final
  observation of an episode gets the messages of its last step.

This is exactly what ``DiscreteComm`` shows online when the team plays the augmented actions
(tested by replaying them through the wrapper).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from teamgail.data.dataset import Demonstrations
from teamgail.data.demonstrations import DemoMeta
from teamgail.envs.comm import VOCAB
from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec

KMEANS_SEED = 0
"""The fixed K-means seed (the heuristic is part of the baseline's definition, not of a run)."""


def previous_obs(obs: np.ndarray, episode_starts: np.ndarray) -> np.ndarray:
    """o(t-1) for every step of ``obs`` [T, ...], zeros at each episode start."""
    prev = np.zeros_like(obs)
    prev[1:] = obs[:-1]
    prev[episode_starts] = 0.0
    return prev


def cluster_messages(demos: Demonstrations, vocab: int = VOCAB, seed: int = KMEANS_SEED, n_init: int = 4) -> np.ndarray:
    """int64 [T, N]: every agent's K-means message at every demo step (one model per agent class)."""
    from sklearn.cluster import KMeans  # lazy: only the comm-lfd baseline needs scikit-learn
    from sklearn.exceptions import ConvergenceWarning
    from threadpoolctl import threadpool_limits

    m = demos.meta
    messages = np.zeros((demos.num_steps, len(m.agent_ids)), dtype=np.int64)
    for cls in dict.fromkeys(m.agent_classes):
        cols = [i for i, c in enumerate(m.agent_classes) if c == cls]
        own = [demos.obs[m.agent_ids[i]] for i in cols]
        feats = [np.concatenate([o, previous_obs(o, demos.episode_starts)], axis=1) for o in own]
        x = np.concatenate(feats, axis=0).astype(np.float64)  # [N_c·T, 2·O_c], agent-major
        k = min(vocab, x.shape[0])
        # One thread: KMeans' OpenMP reductions are then bit-reproducible, so a resumed run rebuilds the same demos.
        with threadpool_limits(limits=1), warnings.catch_warnings():
            # Few distinct observations (e.g. blind agents on a small grid) leave clusters empty; harmless here.
            warnings.simplefilter("ignore", ConvergenceWarning)
            labels = KMeans(n_clusters=k, n_init=n_init, random_state=seed).fit_predict(x)
        messages[:, cols] = labels.reshape(len(cols), demos.num_steps).T
    return messages


def heard_onehot(messages: np.ndarray, vocab: int = VOCAB) -> np.ndarray:
    """float32 [T, N, (N-1)·V]: for each receiver i, the one-hot messages of j ≠ i in canonical order.

    ``messages`` int64 [T, N] with -1 = silent (an all-zero block), the layout ``DiscreteComm`` appends.
    """
    n = messages.shape[1]
    others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, n - 1)
    heard = messages[:, others]  # [T, N, N-1]
    onehot = (heard[..., None] == np.arange(vocab)).astype(np.float32)
    return onehot.reshape(messages.shape[0], n, (n - 1) * vocab)


def kmeans_comm_demos(
    demos: Demonstrations, comm_spec: TeamSpec, vocab: int = VOCAB, seed: int = KMEANS_SEED
) -> Demonstrations:
    """The demonstrations in the ``DiscreteComm`` spaces: product actions, received messages appended to obs.

    ``comm_spec`` is the wrapped env's spec (``DiscreteComm(env).spec``); the result validates against it.
    """
    m = demos.meta
    ids = m.agent_ids
    if comm_spec.agent_ids != ids:
        raise TeamGailError(f"the comm spec's agents {list(comm_spec.agent_ids)} differ from the demos' {list(ids)}.")
    messages = cluster_messages(demos, vocab, seed)  # m(t) [T, N]
    prev = np.full_like(messages, -1)  # m(t-1), silent at an episode start
    prev[1:] = messages[:-1]
    prev[demos.episode_starts] = -1
    heard = heard_onehot(prev, vocab)  # [T, N, (N-1)V]
    ends = demos.episode_starts + demos.episode_lengths - 1
    heard_final = heard_onehot(messages[ends], vocab)  # after an episode's last step: its last messages
    obs = {a: np.concatenate([demos.obs[a], heard[:, i]], axis=1) for i, a in enumerate(ids)}
    final = {a: np.concatenate([demos.final_obs[a], heard_final[:, i]], axis=1) for i, a in enumerate(ids)}
    actions = {a: demos.actions[a] * vocab + messages[:, i] for i, a in enumerate(ids)}
    meta = DemoMeta.for_spec(comm_spec, expert=f"{m.expert}+kmeans{vocab}", seed=m.seed, env_config=m.env_config)
    meta = dataclasses.replace(meta, created=m.created)  # derived data: the source's time keeps it deterministic
    return Demonstrations(
        obs=obs,
        actions=actions,
        rewards=dict(demos.rewards),
        episode_starts=demos.episode_starts,
        episode_lengths=demos.episode_lengths,
        terminated=demos.terminated,
        truncated=demos.truncated,
        final_obs=final,
        meta=meta,
    )
