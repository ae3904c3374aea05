"""Per-episode sources: validated, saved and loaded unchanged, kept through slicing and mixing."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import DatasetError, load_demonstrations, save_demonstrations
from teamgail.data.merge import concat_demonstrations, take_episodes
from teamgail.data.sources import EpisodeSources, default_sources


@pytest.fixture(scope="module")
def demos():  # type: ignore[no-untyped-def]
    return collect_demonstrations("pcp-5x5", 120, 0)


def _sources(k: int) -> EpisodeSources:
    records = ({"source": "human", "agents": ["capture_0"]}, {"source": "heuristic"})
    return EpisodeSources(records, (np.arange(k) % 2).astype(np.int64), np.linspace(1e9, 1e9 + k, k))


def test_sources_round_trip_through_the_file(demos, tmp_path: Path) -> None:
    with_sources = dataclasses.replace(demos, sources=_sources(demos.num_episodes))
    save_demonstrations(tmp_path / "s.h5", with_sources)
    loaded = load_demonstrations(tmp_path / "s.h5")
    assert loaded.equals(with_sources) and not loaded.equals(demos)
    save_demonstrations(tmp_path / "plain.h5", demos)
    assert load_demonstrations(tmp_path / "plain.h5").sources is None  # files without them stay without


@pytest.mark.parametrize(
    "bad",
    [
        lambda k: EpisodeSources((), np.zeros(k, np.int64), np.zeros(k)),
        lambda k: EpisodeSources(({"who": "x"},), np.zeros(k, np.int64), np.zeros(k)),
        lambda k: EpisodeSources(({"source": "human"},), np.ones(k, np.int64), np.zeros(k)),
        lambda k: EpisodeSources(({"source": "human"},), np.zeros(k, np.int32), np.zeros(k)),
        lambda k: EpisodeSources(({"source": "human"},), np.zeros(k, np.int64), np.full(k, np.nan)),
        lambda k: EpisodeSources(({"source": object()},), np.zeros(k, np.int64), np.zeros(k)),
    ],
)
def test_malformed_sources_are_refused(demos, bad) -> None:
    with pytest.raises(DatasetError):
        bad(demos.num_episodes)


def test_sources_must_cover_every_episode(demos) -> None:
    with pytest.raises(DatasetError, match="episodes"):
        dataclasses.replace(demos, sources=_sources(demos.num_episodes - 1))


def test_slicing_and_mixing_keep_each_episodes_source(demos) -> None:
    k = demos.num_episodes
    first = take_episodes(dataclasses.replace(demos, sources=_sources(k)), 3)
    assert first.num_episodes == 3 and first.num_steps == int(demos.episode_lengths[:3].sum())
    assert np.array_equal(first.joint_actions(), demos.joint_actions()[: first.num_steps])
    assert first.sources is not None and first.sources.index.tolist() == [0, 1, 0]
    mixed = concat_demonstrations([first, demos])
    s = default_sources(mixed)
    assert [r["source"] for r in s.records] == ["human", "heuristic", "heuristic"]
    assert s.index.tolist() == [0, 1, 0] + [2] * k  # the plain file's record is its own
    assert mixed.num_episodes == 3 + k and mixed.meta.expert == demos.meta.expert
