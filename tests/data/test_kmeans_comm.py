"""The comm-LFD heuristic messages (ENVS.md §6.4): the augmented demos are what DiscreteComm shows online."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teamgail.data.collect import collect_demonstrations, derive_seeds
from teamgail.data.dataset import check_spec
from teamgail.data.kmeans_comm import cluster_messages, heard_onehot, kmeans_comm_demos, previous_obs
from teamgail.envs.comm import VOCAB, DiscreteComm, split_actions
from teamgail.envs.registry import make_env


@pytest.fixture(scope="module", params=["pcp-5x5", "fc-5x5"])
def demos_and_env(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    """Demos from a single copy (so episodes run back to back) and the wrapped env seeded the same way."""
    env_id = request.param
    demos = collect_demonstrations(env_id, 300, seed=3, num_envs=1)
    env_seed, _ = derive_seeds(3)
    env = DiscreteComm(make_env(env_id, num_envs=1, seed=env_seed))
    return demos, env, env_seed


def test_augmented_demos_match_the_wrapper_online(demos_and_env) -> None:  # type: ignore[no-untyped-def]
    """Replaying the product actions through DiscreteComm reproduces every augmented obs and final obs exactly."""
    demos, env, env_seed = demos_and_env
    aug = kmeans_comm_demos(demos, env.spec)
    check_spec(aug.meta, env.spec)
    ids, classes = aug.meta.agent_ids, env.spec.classes
    obs = env.reset(seed=env_seed)
    ends = set((aug.episode_starts + aug.episode_lengths - 1).tolist())
    episode = 0
    for t in range(aug.num_steps):
        row = 0
        for c in classes:
            for k in range(c.count):
                np.testing.assert_array_equal(obs[c.name][0, k], aug.obs[ids[row]][t], err_msg=f"step {t} {ids[row]}")
                row += 1
        actions = np.array([[aug.actions[a][t] for a in ids]])
        res = env.step(actions)
        if t in ends:
            assert res.done_idx.tolist() == [0]
            row = 0
            for c in classes:
                for k in range(c.count):
                    np.testing.assert_array_equal(res.final_obs[c.name][0, k], aug.final_obs[ids[row]][episode])
                    row += 1
            episode += 1
        else:
            assert res.done_idx.size == 0
        obs = res.obs
    assert episode == aug.num_episodes


def test_env_actions_kept_and_messages_from_kmeans(demos_and_env) -> None:  # type: ignore[no-untyped-def]
    demos, env, _ = demos_and_env
    aug = kmeans_comm_demos(demos, env.spec)
    msgs = cluster_messages(demos)
    for i, a in enumerate(demos.meta.agent_ids):
        env_a, sym = split_actions(aug.actions[a])
        np.testing.assert_array_equal(env_a, demos.actions[a])
        np.testing.assert_array_equal(sym, msgs[:, i])
        assert sym.min() >= 0 and sym.max() < VOCAB
    # Deterministic (fixed seed): a second augmentation is identical.
    assert kmeans_comm_demos(demos, env.spec).equals(aug)


def test_messages_are_cluster_indices_of_two_step_features() -> None:
    """Agents in the same class with the same [o(t), o(t-1)] get the same message; classes cluster separately."""
    demos = collect_demonstrations("pcp-5x5", 400, seed=0, num_envs=4)
    msgs = cluster_messages(demos)
    m = demos.meta
    seen: dict[tuple[str, bytes], int] = {}
    for i, a in enumerate(m.agent_ids):
        o = demos.obs[a]
        feats = np.concatenate([o, previous_obs(o, demos.episode_starts)], axis=1)
        for t in range(demos.num_steps):
            key = (m.agent_classes[i], feats[t].tobytes())
            assert seen.setdefault(key, int(msgs[t, i])) == msgs[t, i]
    # Many distinct features per class, so all 26 clusters are used by the sighted class.
    assert len(np.unique(msgs[:, 0])) == VOCAB


def test_previous_obs_and_heard_onehot_against_loops() -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(7, 3)).astype(np.float32)
    starts = np.array([0, 3, 4])
    prev = previous_obs(obs, starts)
    for t in range(7):
        want = np.zeros(3, np.float32) if t in starts.tolist() else obs[t - 1]
        np.testing.assert_array_equal(prev[t], want)
    msgs = np.array([[-1, -1, -1], [2, 0, 25]])
    heard = heard_onehot(msgs)
    assert heard.shape == (2, 3, 2 * VOCAB) and not heard[0].any()
    for i in range(3):
        others = [j for j in range(3) if j != i]
        for k, j in enumerate(others):
            block = heard[1, i, k * VOCAB : (k + 1) * VOCAB]
            assert block.sum() == 1 and block[msgs[1, j]] == 1


# --- the comm-lfd baseline and rl + BC as runs ---------------------------------------------------

TINY = dict(env="pcp-5x5", iterations=3, num_envs=16, eval_every=3, eval_episodes=5, checkpoint_every=1)


def _tiny(**kw):  # type: ignore[no-untyped-def]
    from teamgail.algos.ppo import PPOConfig
    from teamgail.experiment.config import ImitationConfig, TrainConfig

    imitation = ImitationConfig(demo_steps=300, **kw.pop("imitation", {}))
    return TrainConfig(**TINY, ppo=PPOConfig(rollout_steps=256, epochs=1), imitation=imitation, **kw)


def test_comm_lfd_resolves_to_the_thesis_baseline() -> None:
    from teamgail.errors import TeamGailError
    from teamgail.experiment.config import TrainConfig, resolve

    cfg = resolve(_tiny(method="comm-lfd"))
    assert (cfg.comm_channel, cfg.model.comm, cfg.imitation.discriminator) == ("discrete", "none", "local")
    assert cfg.imitation.reconstruction == 0.0 and cfg.uses_demos
    with pytest.raises(TeamGailError, match="no communication network"):
        resolve(TrainConfig(method="comm-lfd", model=dataclasses.replace(TrainConfig().model, comm="attention")))
    assert not resolve(TrainConfig(method="rl")).uses_demos  # rl learns from demos only with an explicit BC mode
    assert resolve(_tiny(method="rl", imitation={"bc": "online"})).uses_demos


def test_comm_lfd_run_resumes_exactly(tmp_path: Path, killed_at: Callable[[int], Any]) -> None:
    """The K-means demos are rebuilt on resume; the resumed metrics equal an uninterrupted run's."""
    from teamgail.experiment import run as run_mod

    cfg = _tiny(method="comm-lfd", imitation={"bc": "online", "bc_weight": 0.3})
    run_mod.train(cfg, run_dir=tmp_path / "full")
    with killed_at(3):
        run_mod.train(cfg, run_dir=tmp_path / "cut")
    run_mod.resume(tmp_path / "cut")

    def rows(d: Path) -> list[dict[str, str]]:
        return [{k: v for k, v in r.items() if not k.startswith("time_")} for r in run_mod.MetricsFile.read(d)]

    full, cut = rows(tmp_path / "full" / "metrics.csv"), rows(tmp_path / "cut" / "metrics.csv")
    assert full == cut and len(full) == 3
    assert {"imitation_reward", "bc_loss"} <= set(full[0])


def test_rl_with_online_bc_keeps_the_env_reward(tmp_path: Path) -> None:
    """rl + BC (fig. 3): BC loss logged, no discriminator reward; the policy is cloned in the comm spaces."""
    from teamgail.experiment import run as run_mod
    from teamgail.experiment.build import build_run
    from teamgail.experiment.config import resolve

    cfg = _tiny(method="rl", comm_channel="discrete", imitation={"bc": "online", "bc_weight": 0.3})
    run_mod.train(cfg, run_dir=tmp_path / "r")
    row = run_mod.MetricsFile.read(tmp_path / "r" / "metrics.csv")[-1]
    assert "bc_loss" in row and "imitation_reward" not in row
    _, imitation = build_run(resolve(cfg), run_mod.demonstrations(resolve(cfg), tmp_path / "r"))
    assert imitation is not None and imitation.hooks()["reward_fn"] is None
    assert imitation.bc is not None and int(imitation.bc.actions.max()) >= VOCAB  # product actions a·26 + m
