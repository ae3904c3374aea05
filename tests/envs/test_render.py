"""Rendering: ansi layout, RGB pixels, GIF round trip and recording an episode up to its final state."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from teamgail.envs.base import GridFrame
from teamgail.envs.registry import make_env
from teamgail.envs.render import (
    BACKGROUND,
    CLASS_COLOURS,
    HEADER,
    TARGET_COLOURS,
    record_episode,
    render_ansi,
    render_rgb,
    write_gif,
)
from teamgail.errors import TeamGailError
from teamgail.experts.base import RandomController


def _frame(t: int = 0, shift: int = 0) -> GridFrame:
    agents = [("predator", 0, 0), ("predator", 2, 1), ("predator", 2, 1), ("capture", 2, 1), ("capture", shift, 2)]
    return GridFrame(3, agents, {"prey": [(2, 1)], "captured": []}, t)


def _cell(img: np.ndarray, x: int, y: int, cell: int) -> np.ndarray:
    """Pixels of grid cell (x, y) of an image rendered with the header, [cell-1, cell-1, 3]."""
    return img[HEADER + y * cell + 1 : HEADER + (y + 1) * cell, x * cell + 1 : (x + 1) * cell]


def _has(pixels: np.ndarray, colour: tuple[int, int, int]) -> bool:
    return bool((pixels.reshape(-1, 3) == np.array(colour, dtype=np.uint8)).all(-1).any())


def test_ansi_layout_and_legend() -> None:
    lines = render_ansi(_frame(t=5)).splitlines()
    assert lines[0] == "t=5"
    rows = [line.split() for line in lines[1:4]]
    assert rows == [["P", ".", "."], [".", ".", "*P2C"], ["C", ".", "."]]
    assert lines[4].split() == ["P=predator", "C=capture", "*=prey", "x=captured"]
    assert len(lines) == 5


def test_ansi_unknown_names_get_distinct_symbols() -> None:
    f = GridFrame(2, [("zebra", 0, 0), ("zulu", 1, 1)], {"lava": [(1, 0)]})
    text = render_ansi(f)
    legend = text.splitlines()[-1].split()
    symbols = [item.split("=")[0] for item in legend]
    assert len(set(symbols)) == 3 and "Z=zebra" in legend
    assert text != render_ansi(GridFrame(2, [("zebra", 1, 0), ("zulu", 1, 1)], {"lava": [(1, 0)]}))


def test_rgb_shape_and_colours() -> None:
    cell = 20
    img = render_rgb(_frame(), cell=cell)
    assert img.dtype == np.uint8 and img.shape == (HEADER + 3 * cell + 1, 3 * cell + 1, 3)
    assert render_rgb(_frame(), cell=cell, show_t=False).shape == (3 * cell + 1, 3 * cell + 1, 3)
    shared = _cell(img, 2, 1, cell)  # the prey with two predators and a capture agent on it
    assert _has(shared, TARGET_COLOURS["prey"])
    assert _has(shared, CLASS_COLOURS["predator"]) and _has(shared, CLASS_COLOURS["capture"])
    alone = _cell(img, 0, 2, cell)
    assert _has(alone, CLASS_COLOURS["capture"]) and not _has(alone, CLASS_COLOURS["predator"])
    empty = _cell(img, 1, 1, cell)
    assert (empty == np.array(BACKGROUND, dtype=np.uint8)).all()


def test_rgb_colours_are_distinct() -> None:
    colours = list(CLASS_COLOURS.values()) + list(TARGET_COLOURS.values()) + [BACKGROUND]
    assert len(set(colours)) == len(colours)


def test_rgb_different_states_differ() -> None:
    a, b = render_rgb(_frame()), render_rgb(_frame(shift=1))
    assert a.shape == b.shape and not np.array_equal(a, b)
    # Only the moved agent's cells change (the header text is the same at equal t).
    diff = np.argwhere((a != b).any(-1))
    assert diff[:, 1].max() < 2 * 24 + 1 and diff[:, 0].min() >= HEADER + 2 * 24
    assert not np.array_equal(render_rgb(_frame(t=0)), render_rgb(_frame(t=1)))


def test_frames_outside_grid_raise() -> None:
    bad = GridFrame(3, [("predator", 3, 0)], {})
    with pytest.raises(TeamGailError):
        render_rgb(bad)
    with pytest.raises(TeamGailError):
        render_ansi(bad)


def test_gif_round_trip(tmp_path: Path) -> None:
    frames = [render_rgb(_frame(t=t, shift=t % 3), cell=12) for t in range(5)]
    path = write_gif(frames, tmp_path / "deep" / "dir" / "ep.gif", fps=5)
    assert path == tmp_path / "deep" / "dir" / "ep.gif" and path.exists()
    back = iio.imread(path, index=None)
    assert back.shape[:3] == (5, *frames[0].shape[:2])
    # The palette of a few flat colours survives GIF quantisation exactly.
    np.testing.assert_array_equal(back[..., :3], np.stack(frames))
    assert sorted(p.name for p in path.parent.iterdir()) == ["ep.gif"]  # no temp file left behind


def test_gif_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(TeamGailError):
        write_gif([], tmp_path / "a.gif")
    with pytest.raises(TeamGailError):
        write_gif([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)], tmp_path / "a.gif")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("env_id", ["pp-5x5", "pcp-5x5", "fc-5x5"])
def test_record_episode_ends_with_final_state(env_id: str) -> None:
    env = make_env(env_id, num_envs=2)
    frames = record_episode(env, RandomController(env.spec, 2, np.random.default_rng(1)), seed=3)
    assert [f.t for f in frames] == list(range(len(frames)))
    assert env.keep_final_frames is False and env.final_frames == {}  # the hook is switched off again
    # Replay the same seeds by hand: copy 0's first ending must match the last recorded frame.
    ctrl = RandomController(env.spec, 2, np.random.default_rng(1))
    obs = env.reset(3)
    ctrl.reset(np.arange(2))
    while True:
        res = env.step(ctrl.act(obs))
        if 0 in res.done_idx:
            break
        ctrl.reset(res.done_idx)
        obs = res.obs
    d = int(np.flatnonzero(res.done_idx == 0)[0])
    assert frames[-1].t == res.episode_length[d]
    n = env.spec.grid_size
    for name, sl in env.spec.class_slices.items():
        xy = np.array([(x, y) for _, x, y in frames[-1].agents[sl]])
        np.testing.assert_allclose(res.final_obs[name][d, :, :2], xy / (n - 1) * 2 - 1, atol=1e-6)


def test_record_episode_success_and_max_frames() -> None:
    # A tiny grid so that random play finishes the task well before the horizon.
    env = make_env("pp-5x5", num_envs=1, size=3, n_predators=2, max_steps=200)
    frames = record_episode(env, RandomController(env.spec, 1, np.random.default_rng(0)), seed=0)
    last = frames[-1]
    assert 1 <= last.t < 200
    assert all((x, y) == last.targets["prey"][0] for _, x, y in last.agents)  # terminal: everyone on the prey
    assert not all((x, y) == frames[-2].targets["prey"][0] for _, x, y in frames[-2].agents)
    short = record_episode(env, RandomController(env.spec, 1, np.random.default_rng(0)), seed=0, max_frames=3)
    assert len(short) == 3 and [f.t for f in short] == [0, 1, 2]
    with pytest.raises(TeamGailError):
        record_episode(env, RandomController(env.spec, 2, np.random.default_rng(0)), seed=0)


def test_gif_frames_carry_one_legend_naming_every_class_and_cell_kind() -> None:
    from teamgail.envs.render import LEGEND_ROW, gif_frames, legend_strip

    first = GridFrame(5, [("predator", 0, 0), ("capture", 4, 4)], {"prey": [(2, 2)]}, t=0)
    last = GridFrame(5, [("predator", 2, 2), ("capture", 2, 2)], {"prey": [(2, 2)], "captured": [(2, 2)]}, t=3)
    images = gif_frames([first, last], cell=48)
    grid_h = render_rgb(first, cell=48).shape[0]
    (shape,) = {img.shape for img in images}  # one size for every frame, as a GIF needs
    assert shape[1:] == (5 * 48 + 1, 3) and (shape[0] - grid_h) % LEGEND_ROW == 0 and shape[0] > grid_h
    strips = [img[grid_h:] for img in images]
    assert np.array_equal(strips[0], strips[1])  # "captured", seen only at the end, is in every frame's legend
    colours = {tuple(c) for c in strips[0].reshape(-1, 3)}
    for name in ("predator", "capture"):
        assert CLASS_COLOURS[name] in colours
    for name in ("prey", "captured"):
        assert TARGET_COLOURS[name] in colours
    narrow = legend_strip(["predator", "capture"], ["prey", "captured"], width=80)
    assert narrow.shape[0] > LEGEND_ROW  # wraps onto more rows when the grid is narrow
    image = np.zeros((10, 10, 3), np.uint8)  # a frame an external env drew itself stays as it is
    assert gif_frames([image])[0] is image
