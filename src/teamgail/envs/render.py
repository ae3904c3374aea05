"""Drawing grid frames: ansi text, numpy RGB images, atomic GIF files and recording one episode of a batched env."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Protocol

import imageio.v3 as iio
import numpy as np
from PIL import Image, ImageDraw

from teamgail.atomic import atomic_path
from teamgail.envs.base import BatchedEnv, GridFrame, Obs
from teamgail.errors import TeamGailError

# Symbols and colours of the classes and target kinds the thesis envs use; unknown names get fallbacks.
CLASS_SYMBOLS = {"predator": "P", "capture": "C", "perception": "S", "action": "F"}
TARGET_SYMBOLS = {"prey": "*", "captured": "x", "fire": "#", "front": "~"}
_FALLBACK_TARGET_SYMBOLS = "+@%&=o"
CLASS_COLOURS = {
    "predator": (40, 90, 220),
    "capture": (230, 120, 20),
    "perception": (20, 170, 190),
    "action": (150, 40, 180),
}
TARGET_COLOURS = {
    "prey": (90, 200, 90),
    "captured": (120, 120, 120),
    "fire": (225, 50, 40),
    "front": (250, 210, 60),
}
_FALLBACK_COLOURS = ((200, 60, 140), (110, 80, 40), (60, 60, 200), (0, 130, 90), (180, 180, 0))
BACKGROUND = (245, 245, 245)
GRID_LINE = (190, 190, 190)
HEADER = 14
"""Height in pixels of the strip above the grid that shows the step count."""


class Controller(Protocol):
    """The part of ``experts.base.TeamController`` that ``record_episode`` uses (envs never import experts)."""

    num_envs: int

    def reset(self, idx: np.ndarray) -> None: ...

    def act(self, obs: Obs) -> np.ndarray: ...


def _symbols(names: list[str], known: dict[str, str], fallback: str) -> dict[str, str]:
    """A distinct one-character symbol per name: the known one, else a letter of the name, else a fallback."""
    out: dict[str, str] = {}
    used = set(known.values())
    for name in names:
        if name in known:
            out[name] = known[name]
            continue
        options = [c for c in name.upper() + fallback if c.strip() and c not in used]
        out[name] = options[0] if options else "?"
        used.add(out[name])
    return out


def _class_order(frame: GridFrame) -> list[str]:
    """Agent class names in order of first appearance (the canonical order)."""
    return list(dict.fromkeys(c for c, _, _ in frame.agents))


def _check_in_grid(frame: GridFrame) -> None:
    """Raise when an agent or target lies outside the N x N grid (a bug in the env, not silently clipped)."""
    cells = [(x, y) for _, x, y in frame.agents] + [c for cs in frame.targets.values() for c in cs]
    bad = [c for c in cells if not (0 <= c[0] < frame.size and 0 <= c[1] < frame.size)]
    if bad:
        raise TeamGailError(f"frame has cells outside the {frame.size}x{frame.size} grid: {bad[:3]}.")


def render_ansi(frame: GridFrame) -> str:
    """The frame as text: a header with t, N rows of cells, then a legend of the symbols used.

    Each cell lists its target symbols, then one symbol per agent class present followed by the
    count when more than one agent of that class shares the cell (``*P3`` = three predators on
    the prey); empty cells are ``.``. Cells are padded to a common width so columns line up.
    """
    _check_in_grid(frame)
    classes = _class_order(frame)
    csym = _symbols(classes, CLASS_SYMBOLS, "ABDEGHIJKLMNOQRTUVWYZ")
    tsym = _symbols(list(frame.targets), TARGET_SYMBOLS, _FALLBACK_TARGET_SYMBOLS)
    cells = [["" for _ in range(frame.size)] for _ in range(frame.size)]
    for kind, coords in frame.targets.items():
        for x, y in set(coords):
            cells[y][x] += tsym[kind]
    counts: dict[tuple[int, int, str], int] = {}
    for c, x, y in frame.agents:
        counts[(x, y, c)] = counts.get((x, y, c), 0) + 1
    for c in classes:  # class order keeps a mixed cell's symbols in canonical order
        for (x, y, cc), k in counts.items():
            if cc == c:
                cells[y][x] += csym[c] + (str(k) if k > 1 else "")
    width = max(1, max(len(s) for row in cells for s in row))
    lines = [f"t={frame.t}"]
    lines += [" ".join((s or ".").ljust(width) for s in row).rstrip() for row in cells]
    legend = [f"{csym[c]}={c}" for c in classes] + [f"{tsym[k]}={k}" for k in frame.targets]
    lines.append("  ".join(legend))
    return "\n".join(lines) + "\n"


def _colour_map(names: list[str], known: dict[str, tuple[int, int, int]], skip: int = 0) -> dict[str, np.ndarray]:
    """An RGB colour per name: the known one, else the fallback palette in order of appearance."""
    out: dict[str, np.ndarray] = {}
    k = skip
    for name in names:
        if name in known:
            out[name] = np.array(known[name], dtype=np.uint8)
        else:
            out[name] = np.array(_FALLBACK_COLOURS[k % len(_FALLBACK_COLOURS)], dtype=np.uint8)
            k += 1
    return out


def _disc(img: np.ndarray, cx: float, cy: float, r: float, colour: np.ndarray) -> None:
    """Fill a disc of radius r centred at pixel (cx, cy), with a dark rim so touching discs stay separate."""
    h, w = img.shape[:2]
    y0, y1 = max(0, int(cy - r - 1)), min(h, int(cy + r + 2))
    x0, x1 = max(0, int(cx - r - 1)), min(w, int(cx + r + 2))
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d2 = (xx + 0.5 - cx) ** 2 + (yy + 0.5 - cy) ** 2
    patch = img[y0:y1, x0:x1]
    patch[d2 <= r * r] = (colour * 0.55).astype(np.uint8)
    inner = max(r - max(1.0, r * 0.18), 0.5)
    patch[d2 <= inner * inner] = colour


def render_rgb(frame: GridFrame | np.ndarray, cell: int = 24, show_t: bool = True) -> np.ndarray:
    """The frame as an image, uint8 [H, W, 3] with W = N·cell + 1 and H = W (+ HEADER when ``show_t``).

    Targets fill their cells, each later kind as a smaller nested square so overlaps stay
    visible (e.g. a front on a fire); agents are discs in their class colour, packed into a
    ceil(sqrt(k)) x ceil(sqrt(k)) sub-grid when k agents share a cell. A frame that is already
    an image (external envs draw themselves, ``envs/external.py``) is returned as is.
    """
    if isinstance(frame, np.ndarray):
        return frame
    if cell < 4:
        raise TeamGailError(f"cell must be at least 4 pixels, got {cell}.")
    _check_in_grid(frame)
    n = frame.size
    side = n * cell + 1
    img = np.empty((side, side, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    tcol = _colour_map(list(frame.targets), TARGET_COLOURS)
    for layer, (kind, coords) in enumerate(frame.targets.items()):
        inset = 1 + min(layer * max(1, cell // 8), cell // 3)
        for x, y in set(coords):
            img[y * cell + inset : (y + 1) * cell + 1 - inset, x * cell + inset : (x + 1) * cell + 1 - inset] = tcol[
                kind
            ]
    img[::cell, :] = GRID_LINE
    img[:, ::cell] = GRID_LINE
    classes = _class_order(frame)
    ccol = _colour_map(classes, CLASS_COLOURS, skip=sum(k not in TARGET_COLOURS for k in frame.targets))
    by_cell: dict[tuple[int, int], list[str]] = {}
    for c, x, y in frame.agents:
        by_cell.setdefault((x, y), []).append(c)
    for (x, y), members in by_cell.items():
        k = math.ceil(math.sqrt(len(members)))
        sub = (cell - 2) / k
        for j, c in enumerate(members):
            cx = x * cell + 1 + sub * (j % k + 0.5)
            cy = y * cell + 1 + sub * (j // k + 0.5)
            _disc(img, cx, cy, max(sub * 0.34, 1.0), ccol[c])
    if not show_t:
        return img
    header = Image.new("RGB", (side, HEADER), BACKGROUND)
    ImageDraw.Draw(header).text((2, 1), f"t={frame.t}", fill=(0, 0, 0))
    return np.concatenate([np.asarray(header, dtype=np.uint8), img], axis=0)


LEGEND_ROW = 16
"""Height in pixels of one row of the legend under a GIF's grid."""


def legend_strip(classes: list[str], targets: list[str], width: int) -> np.ndarray:
    """What the shapes and colours mean, uint8 [H, width, 3]: a disc per agent class, a square per cell kind.

    Colours are chosen as ``render_rgb`` chooses them for frames with these names; entries wrap onto
    as many rows of ``LEGEND_ROW`` pixels as ``width`` needs.
    """
    tcol = _colour_map(targets, TARGET_COLOURS)
    ccol = _colour_map(classes, CLASS_COLOURS, skip=sum(k not in TARGET_COLOURS for k in targets))
    entries = [(c, "disc", ccol[c]) for c in classes] + [(k, "square", tcol[k]) for k in targets]
    placed: list[tuple[int, int, str, str, np.ndarray]] = []
    x, row = 2, 0
    for label, shape, colour in entries:
        w = 14 + 6 * len(label) + 10  # swatch, text of the default 6-pixel font, gap
        if x > 2 and x + w > width:
            x, row = 2, row + 1
        placed.append((x, row, label, shape, colour))
        x += w
    img = Image.new("RGB", (width, LEGEND_ROW * (row + 1)), BACKGROUND)
    draw = ImageDraw.Draw(img)
    for x, r, label, shape, colour in placed:
        y, fill = r * LEGEND_ROW + 2, tuple(int(v) for v in colour)
        if shape == "disc":
            draw.ellipse((x, y, x + 11, y + 11), fill=fill, outline=tuple(int(v * 0.55) for v in colour))
        else:
            draw.rectangle((x, y, x + 11, y + 11), fill=fill)
        draw.text((x + 15, y), label, fill=(0, 0, 0))
    return np.asarray(img, dtype=np.uint8)


BAR_ROW = 16
"""Height in pixels of one agent's row of message bars under a GIF's grid."""


def bar_strip(values: np.ndarray, labels: list[str], width: int) -> np.ndarray:
    """One row of bars per agent, uint8 [N·BAR_ROW, width, 3]: values [N, K] in [-1, 1] (clipped), K bars each.

    A bar grows up from the row's middle line for a positive value (blue) and down for a negative one
    (red), so a message vector (or attention weights, all ≥ 0) reads at a glance frame by frame.
    """
    values = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), -1.0, 1.0)
    n, k = values.shape
    label_w = 6 * max((len(s) for s in labels), default=0) + 6
    bar_w = max(1, (width - label_w - 2) // max(k, 1))
    img = Image.new("RGB", (width, BAR_ROW * n), BACKGROUND)
    draw = ImageDraw.Draw(img)
    half = BAR_ROW // 2 - 1
    for i, (row, label) in enumerate(zip(values, labels)):
        mid = i * BAR_ROW + BAR_ROW // 2
        draw.text((2, mid - 5), label, fill=(0, 0, 0))
        draw.line((label_w, mid, label_w + bar_w * k, mid), fill=GRID_LINE)
        for j, v in enumerate(row):
            h = int(abs(v) * half + 0.5)
            if h:
                x = label_w + j * bar_w
                top, bottom = (mid - h, mid) if v > 0 else (mid, mid + h)
                draw.rectangle((x, top, x + max(bar_w - 2, 0), bottom), fill=(40, 90, 220) if v > 0 else (220, 60, 40))
    return np.asarray(img, dtype=np.uint8)


def gif_frames(
    frames: list[GridFrame] | list[np.ndarray],
    cell: int = 48,
    bars: list[np.ndarray] | None = None,
    bar_labels: list[str] | None = None,
) -> list[np.ndarray]:
    """Images of an episode's frames, each with the step count above and one legend (for every name seen) below.

    ``bars``: per frame, values [N, K] drawn as a ``bar_strip`` between grid and legend (e.g. the
    messages each agent sent at that frame), rows labelled ``bar_labels``. Frames an env drew
    itself (external envs: images already) are returned as they are.
    """
    images = [render_rgb(f, cell=cell) for f in frames]
    if bars is not None:
        if len(bars) != len(images):
            raise TeamGailError(f"gif_frames got {len(bars)} bar rows for {len(images)} frames.")
        labels = bar_labels or [str(i) for i in range(np.shape(bars[0])[0])]
        images = [np.concatenate([img, bar_strip(b, labels, img.shape[1])], axis=0) for img, b in zip(images, bars)]
    grid = [f for f in frames if isinstance(f, GridFrame)]
    if not grid or len(grid) != len(frames):
        return images
    classes = list(dict.fromkeys(c for f in grid for c in _class_order(f)))
    targets = list(dict.fromkeys(k for f in grid for k in f.targets))
    strip = legend_strip(classes, targets, images[0].shape[1])
    return [np.concatenate([img, strip], axis=0) for img in images]


def write_gif(frames: list[np.ndarray], path: str | os.PathLike[str], fps: int = 4) -> Path:
    """Write RGB frames uint8 [H, W, 3] (all one size) as a looping GIF, atomically; returns the path.

    Note: the GIF encoder merges identical consecutive frames into one longer frame; frames from
    ``render_rgb`` with ``show_t`` always differ.
    """
    if not frames:
        raise TeamGailError("write_gif needs at least one frame.")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
        raise TeamGailError(f"write_gif needs frames of one shape [H, W, 3], got shapes {sorted(shapes)}.")
    if fps < 1:
        raise TeamGailError(f"fps must be a positive integer, got {fps}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack([np.asarray(f, dtype=np.uint8) for f in frames])
    with atomic_path(path, suffix=".tmp.gif") as tmp:  # readers never see a half-written file
        iio.imwrite(tmp, stack, extension=".gif", duration=1000 / fps, loop=0)
    return path


def record_episode(
    env: BatchedEnv, controller: Controller, seed: int, max_frames: int | None = None
) -> list[GridFrame]:
    """Frames of one episode of copy 0, from the initial state to the final one (before the auto-reset).

    ``env.reset(seed)`` starts every copy; the controller acts for all E copies (other copies just
    run along). At most ``max_frames`` frames are kept when given (the recording then stops early).
    """
    if controller.num_envs != env.num_envs:
        raise TeamGailError(f"controller is built for {controller.num_envs} copies but the env has {env.num_envs}.")
    if max_frames is not None and max_frames < 1:
        raise TeamGailError(f"max_frames must be a positive integer, got {max_frames}.")
    limit = max_frames if max_frames is not None else env.spec.max_steps + 1
    previous = env.keep_final_frames
    env.keep_final_frames = True
    try:
        obs = env.reset(seed)
        controller.reset(np.arange(env.num_envs))
        frames = [env.frame(0)]
        while len(frames) < limit:
            res = env.step(controller.act(obs))
            if 0 in env.final_frames:
                frames.append(env.final_frames[0])
                break
            frames.append(env.frame(0))
            controller.reset(res.done_idx)
            obs = res.obs
    finally:
        env.keep_final_frames = previous
        if not previous:
            env.final_frames = {}  # leave no frames behind that a later step would not refresh
    return frames
