"""Fuzzing the loaders of untrusted files: config.json and checkpoints raise TeamGailError or load, nothing else.

The dataset loader has its own fuzz test (tests/data/test_dataset.py). Every test here is
derandomized (the same examples on every run) and keeps no example database.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reliability_helpers import TINY

from teamgail.algos.trainer import train_iteration
from teamgail.errors import TeamGailError
from teamgail.experiment import run as run_mod
from teamgail.experiment.checkpoint import load_checkpoint, restore_run, restored_best, run_state
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig, load_config, resolve, to_dict

FUZZ = settings(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

WORDS = ["pp-5x5", "pcp-10x10", "ours", "rl", "control", "attention", "none", "cpu", "cuda", "mixed", "online", "auto"]
LEAVES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 70),
    st.integers(min_value=-(2**80), max_value=2**80),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.sampled_from(WORDS),
)
JSON = st.recursive(
    LEAVES,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=6,
)


def _load(text: str) -> TrainConfig | None:
    """load_config + resolve (what `train --config` does) on ``text``; None when refused with a TeamGailError."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "config.json"
        path.write_text(text)
        try:
            return resolve(load_config(path))
        except TeamGailError as err:
            assert str(err) and "\n" not in " ".join(str(err).split())
            return None


@settings(FUZZ, max_examples=150)
@given(doc=JSON)
def test_arbitrary_json_documents(doc: Any) -> None:
    _load(json.dumps(doc))


FIELDS: list[tuple[str, ...]] = [(f.name,) for f in dataclasses.fields(TrainConfig)]
for _section, _cls in (("model", ModelConfig), ("imitation", ImitationConfig), ("ppo", type(TINY.ppo))):
    FIELDS += [(_section, f.name) for f in dataclasses.fields(_cls)]


@settings(FUZZ, max_examples=200)
@given(data=st.data())
def test_mutated_valid_configs(data: st.DataObject) -> None:
    doc = to_dict(resolve(dataclasses.replace(TINY, method=data.draw(st.sampled_from(["rl", "ours", "control"])))))
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from([*FIELDS, ("unknown",), ("ppo", "unknown"), ("model",), ("ppo",)]))
        parent = doc
        for key in path[:-1]:
            parent = parent.setdefault(key, {}) if isinstance(parent, dict) else {}
        if isinstance(parent, dict):
            if data.draw(st.booleans(), label="delete") and path[-1] in parent:
                del parent[path[-1]]
            else:
                parent[path[-1]] = data.draw(JSON, label="value")
    cfg = _load(json.dumps(doc))
    if cfg is not None:  # accepted: a fully valid config that survives its own JSON round trip
        floats = [getattr(cfg.ppo, f.name) for f in dataclasses.fields(cfg.ppo)]
        assert all(math.isfinite(v) for v in floats if isinstance(v, float))
        assert cfg.seed >= 0 and cfg.num_envs >= 1 and cfg.iterations >= 1
        assert _load(json.dumps(to_dict(cfg))) == cfg


@pytest.mark.parametrize(
    "text",
    [
        "",
        "\x00\xff",
        "[" * 100_000 + "]" * 100_000,  # deeper than the interpreter's stack
        '{"seed": ' + "1" * 5000 + "}",  # more digits than int() accepts
        '{"ppo": {"lr": 1e999}}',
        '{"ppo": {"lr": NaN}}',
        '{"num_envs": 1' + "0" * 40 + "}",
        '{"seed": 1, "seed": -1}',
        '{"model": []}',
    ],
)
def test_hostile_config_texts(text: str) -> None:
    assert _load(text) is None


# --- checkpoints -----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A real checkpoint of a small `ours` run (learner, discriminator, reverse model, samplers) and a run for it."""
    torch.set_num_threads(1)
    cfg = dataclasses.replace(  # as small as a run gets, so that one iteration costs ~20 ms
        TINY,
        method="ours",
        iterations=1,
        num_envs=4,
        eval_every=1,
        eval_episodes=2,
        model=ModelConfig(hidden=8),
        ppo=dataclasses.replace(TINY.ppo, rollout_steps=32, segments_per_minibatch=2),
        imitation=ImitationConfig(demo_steps=100, disc_hidden=8, disc_batch=16, reverse_hidden=8),
    )
    run_dir = tmp_path_factory.mktemp("ckpt") / "run"
    run_mod.train(cfg, run_dir=run_dir)
    resolved = resolve(cfg)
    learner, imitation = run_mod.setup_run(resolved, run_dir)
    data = (run_dir / "checkpoint.pt").read_bytes()
    return {"bytes": data, "state": load_checkpoint(run_dir / "checkpoint.pt"), "learner": learner, "im": imitation}


def _restore_or_refuse(ckpt: dict[str, Any], state: dict[str, Any]) -> bool:
    """restore_run (and the best-policy record) into the prepared run: True when accepted, False when refused."""
    try:
        restore_run(ckpt["learner"], ckpt["im"], state)
        restored_best(ckpt["learner"], state)
        return True
    except TeamGailError:
        return False


@settings(FUZZ, max_examples=200)
@given(data=st.data())
def test_byte_mutated_checkpoints(ckpt: dict[str, Any], data: st.DataObject) -> None:
    raw = bytearray(ckpt["bytes"])
    n = len(raw)
    # positions: anywhere, the zip's local header + pickle at the start, its central directory at the end
    pos = st.one_of(st.integers(0, n - 1), st.integers(0, 8000), st.integers(max(n - 6000, 0), n - 1))
    kind = data.draw(st.sampled_from(["flip", "truncate", "insert", "zero"]))
    if kind == "flip":
        for p in data.draw(st.lists(pos, min_size=1, max_size=4)):
            raw[p] ^= data.draw(st.integers(1, 255))
    elif kind == "truncate":
        raw = raw[: data.draw(pos)]
    elif kind == "insert":
        p = data.draw(pos)
        raw[p:p] = data.draw(st.binary(min_size=1, max_size=16))
    else:
        p = data.draw(pos)
        raw[p : p + data.draw(st.integers(1, 512))] = bytes(min(512, n - p))[: max(0, n - p)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "checkpoint.pt"
        path.write_bytes(bytes(raw))
        try:
            state = load_checkpoint(path)
        except TeamGailError:
            return
    _restore_or_refuse(ckpt, state)


def _paths(x: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path of a nested dict/list state."""
    out = [prefix] if prefix else []
    items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list) else []
    for k, v in items:
        out += _paths(v, (*prefix, k))
    return out


REPLACEMENTS = st.one_of(
    st.none(),
    st.integers(-5, 5),
    st.just(2**70),
    st.floats(allow_nan=True),
    st.text(max_size=5),
    st.just({}),
    st.just([]),
    st.builds(
        lambda shape, dt: torch.zeros(shape, dtype=dt),
        st.lists(st.integers(0, 3), max_size=3),
        st.sampled_from([torch.float32, torch.int64, torch.bool, torch.uint8]),
    ),
)


@pytest.mark.filterwarnings("ignore::UserWarning")  # torch warns about odd indices in mutated states
@settings(FUZZ, max_examples=120)
@given(data=st.data())
def test_well_formed_checkpoints_with_wrong_content(ckpt: dict[str, Any], data: st.DataObject) -> None:
    """A well-formed state with a value replaced, a key deleted or added: refused, or a run can train from it."""
    state = copy.deepcopy(ckpt["state"])
    paths = _paths(state)
    for _ in range(data.draw(st.integers(1, 2))):
        path = data.draw(st.sampled_from(paths))
        parent = state
        try:
            for key in path[:-1]:
                parent = parent[key]
            action = data.draw(st.sampled_from(["replace", "delete", "add"]))
            if action == "replace":
                parent[path[-1]] = data.draw(REPLACEMENTS)
            elif action == "delete" and isinstance(parent, dict):
                del parent[path[-1]]
            elif isinstance(parent, dict):
                parent["extra"] = data.draw(REPLACEMENTS)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed this path
    # restored from memory: the file round trip (~50 ms) is exercised by the tests around this one
    if _restore_or_refuse(ckpt, state):
        # accepted: then the run must be able to train from it (or stop with a TeamGailError)
        learner, im = ckpt["learner"], ckpt["im"]
        try:
            train_iteration(learner, **im.hooks())
        except TeamGailError:
            pass
        finally:
            restore_run(learner, im, ckpt["state"])
        assert run_state(learner, im).keys() == ckpt["state"].keys() - {"best"}  # the loop adds its best record


@pytest.mark.parametrize(
    "header", [{"format": torch.zeros(2)}, {"version": torch.ones(3)}, {"version": 2}, {"version": "1"}]
)
def test_checkpoint_header_of_wrong_type(ckpt: dict[str, Any], tmp_path: Path, header: dict[str, Any]) -> None:
    path = tmp_path / "checkpoint.pt"
    buf = io.BytesIO()
    torch.save({**ckpt["state"], **header}, buf)
    path.write_bytes(buf.getvalue())
    with pytest.raises(TeamGailError, match="checkpoint"):
        load_checkpoint(path)


@pytest.mark.parametrize("bad", [[], [1, 2], "x", 3])
def test_optimizer_state_entry_of_wrong_type_is_refused(ckpt: dict[str, Any], bad: Any) -> None:
    """A parameter's Adam state that is not a dict (once found by the fuzzer as an empty list) is refused."""
    state = copy.deepcopy(ckpt["state"])
    opt_state = state["optimizer"]["state"]
    opt_state[next(iter(opt_state))] = bad
    try:
        assert not _restore_or_refuse(ckpt, state)
    finally:
        restore_run(ckpt["learner"], ckpt["im"], ckpt["state"])
