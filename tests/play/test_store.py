"""Recording: episodes are appended in the validated schema with their provenance, atomically and crash-safely."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from play_helpers import play_random

from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import DatasetError, load_demonstrations, save_demonstrations
from teamgail.data.inspect import summarize
from teamgail.errors import TeamGailError


def test_episodes_are_appended_with_their_actions_and_provenance(session_factory, tmp_path: Path) -> None:
    s = session_factory(agent="all", seed=3)
    log = play_random(s, 3, np.random.default_rng(1))
    demos = load_demonstrations(tmp_path / "human.h5", s.spec)
    assert demos.num_episodes == 3
    assert demos.episode_lengths.tolist() == [len(ep) for ep in log]
    pressed = np.array([[step[i] for i in range(s.spec.n_agents)] for ep in log for step in ep])
    assert np.array_equal(demos.joint_actions(), pressed)
    assert demos.meta.expert == "human" and demos.sources is not None
    (record,) = demos.sources.records
    assert record["source"] == "human" and record["agents"] == list(s.spec.agent_ids)
    assert record["env_id"] == "pcp-5x5" and record["seed"] == 3 and record["teamgail_version"]
    assert np.all(np.diff(demos.sources.recorded) >= 0) and demos.sources.recorded[0] > 1e9
    # a second session appends to the same file under its own record
    s2 = session_factory(agent="capture_0", teammates="random", seed=4)
    assert s2.store.episodes_before == 3
    play_random(s2, 2, np.random.default_rng(2))
    demos = load_demonstrations(tmp_path / "human.h5", s.spec)
    assert demos.num_episodes == 5 and demos.sources is not None
    assert demos.sources.index.tolist() == [0, 0, 0, 1, 1]
    assert demos.sources.records[1]["agents"] == ["capture_0"] and demos.sources.records[1]["teammates"] == "random"


def test_human_episodes_join_a_heuristic_file_and_inspect_tells_them_apart(session_factory, tmp_path: Path) -> None:
    out = tmp_path / "mixed.h5"
    heuristic = collect_demonstrations("pcp-5x5", 100, 0)
    save_demonstrations(out, heuristic)
    s = session_factory(agent="predator_1", out=out, seed=5)
    play_random(s, 2, np.random.default_rng(3))
    demos = load_demonstrations(out, s.spec)
    k = heuristic.num_episodes
    assert demos.num_episodes == k + 2
    assert np.array_equal(demos.joint_actions()[: heuristic.num_steps], heuristic.joint_actions())
    assert demos.sources is not None and demos.sources.index.tolist() == [0] * k + [1, 1]
    text = summarize(demos)
    assert f"heuristic: {k} episodes" in text and "human: 2 episodes" in text
    assert "predator_1" in text.split("sources:")[1]


@pytest.mark.parametrize("what", ["other env", "other horizon", "not a dataset", "newer schema"])
def test_an_unusable_output_file_is_refused_before_playing(session_factory, tmp_path: Path, what: str) -> None:
    out = tmp_path / "x.h5"
    if what == "other env":
        save_demonstrations(out, collect_demonstrations("pp-5x5", 30, 0))
    elif what == "other horizon":
        save_demonstrations(out, collect_demonstrations("pcp-5x5", 30, 0, max_steps=30))
    elif what == "not a dataset":
        out.write_bytes(b"hello")
    else:
        save_demonstrations(out, collect_demonstrations("pcp-5x5", 30, 0))
        data = bytearray(out.read_bytes())
        data[: len(b"teamgail-demonstrations schema=1")] = b"teamgail-demonstrations schema=7"
        out.write_bytes(bytes(data))
    before = out.read_bytes()
    with pytest.raises(TeamGailError) as err:
        session_factory(out=out)
    assert str(err.value).count(".") >= 1 and "\n" not in str(err.value)
    assert out.read_bytes() == before


def test_a_failed_write_keeps_the_saved_episodes(session_factory, tmp_path: Path, monkeypatch) -> None:
    from teamgail.data import dataset as dataset_mod

    s = session_factory(seed=6)
    play_random(s, 2, np.random.default_rng(4))
    saved = (tmp_path / "human.h5").read_bytes()

    def dying(f, demos):  # type: ignore[no-untyped-def]
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(dataset_mod, "_write", dying)  # the next finished episode meets a full disk
    for _ in s.played:  # one step of the next episode (clears the last message)
        s.press(" ")
    assert s.message == ""
    rng = np.random.default_rng(5)
    while not s.message:
        s.press(("ArrowUp", "ArrowRight", "ArrowDown", "ArrowLeft", " ")[int(rng.integers(5))])
    assert s.message.startswith("episode not saved") and s.episodes_saved == 2
    assert (tmp_path / "human.h5").read_bytes() == saved
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "a temporary file was left behind"


WRITER = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import numpy as np
    sys.path.insert(0, {tests!r})
    from play_helpers import play_random
    from teamgail.play.command import build_session
    s = build_session("pcp-5x5", Path({out!r}), "all", "expert", 0)
    print("ready", flush=True)
    play_random(s, 10_000, np.random.default_rng(0))
    """
)


def test_a_killed_server_loses_at_most_the_episode_in_progress(tmp_path: Path) -> None:
    """SIGKILL a process that appends episodes as fast as it can, at several moments: the file always loads."""
    out = tmp_path / "killed.h5"
    code = WRITER.format(tests=str(Path(__file__).parent), out=str(out))
    counts = []
    for delay in (0.4, 0.9, 1.3):
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        demos = load_demonstrations(out)  # never corrupt, never half-written
        counts.append(demos.num_episodes)
        assert demos.sources is not None and demos.sources.index.shape == (demos.num_episodes,)
    assert counts == sorted(counts) and counts[-1] > 0, counts  # every kill kept what was saved before it
    with pytest.raises(DatasetError):
        load_demonstrations(tmp_path / "absent.h5")
