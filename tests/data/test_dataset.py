"""Tests of the demonstration HDF5 format: round trip, atomic writes, and one clear DatasetError per bad input."""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teamgail.data import dataset as ds
from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import (
    DatasetError,
    Demonstrations,
    load_demonstrations,
    save_demonstrations,
    validate_demonstrations,
)
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.experts.base import RandomController
from teamgail.spaces import AgentClass, TeamSpec


@pytest.fixture(scope="module")
def demos() -> Demonstrations:
    return collect_demonstrations("pp-5x5", 120, seed=7, controller_factory=RandomController, num_envs=4)


@pytest.fixture(scope="module")
def good_file(demos: Demonstrations, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_demonstrations(tmp_path_factory.mktemp("good") / "demos.h5", demos)


def _copy(good: Path, tmp: Path) -> Path:
    dst = tmp / "copy.h5"
    shutil.copyfile(good, dst)
    return dst


def _load_error(path: Path, spec: TeamSpec | None = None) -> str:
    with pytest.raises(DatasetError) as info:
        load_demonstrations(path, spec)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_round_trip_equal(demos: Demonstrations, good_file: Path) -> None:
    back = load_demonstrations(good_file, make_env("pp-5x5").spec)
    assert back.equals(demos)
    assert back.meta == demos.meta
    assert back.meta.env_config["max_steps"] == 20 and back.meta.seed == 7
    assert list(back.obs) == list(demos.meta.agent_ids)
    assert back.class_obs()["predator"].shape == (back.num_steps, 3, 5)
    assert back.class_final_obs()["predator"].shape == (back.num_episodes, 3, 5)
    np.testing.assert_array_equal(back.joint_actions()[:, 1], back.actions["predator_1"])


def test_seed_none_round_trips(demos: Demonstrations, tmp_path: Path) -> None:
    d = dataclasses.replace(demos, meta=dataclasses.replace(demos.meta, seed=None))
    assert load_demonstrations(save_demonstrations(tmp_path / "s.h5", d)).meta.seed is None


def test_refuses_overwrite_without_force(demos: Demonstrations, tmp_path: Path) -> None:
    path = save_demonstrations(tmp_path / "d.h5", demos)
    with pytest.raises(TeamGailError, match="--force") as info:
        save_demonstrations(path, demos)
    assert str(path) in str(info.value)
    save_demonstrations(path, demos, force=True)
    assert load_demonstrations(path).equals(demos)


def test_interrupted_write_leaves_nothing(
    demos: Demonstrations, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_write = ds._write

    def failing_write(f: h5py.File, d: Demonstrations) -> None:
        real_write(f, d)  # the file is fully populated, then the "crash" happens before the rename
        raise RuntimeError("simulated crash")

    monkeypatch.setattr(ds, "_write", failing_write)
    with pytest.raises(RuntimeError):
        save_demonstrations(tmp_path / "new.h5", demos)
    assert list(tmp_path.iterdir()) == []
    # an interrupted overwrite keeps the old file intact
    monkeypatch.setattr(ds, "_write", real_write)
    old = save_demonstrations(tmp_path / "old.h5", demos)
    before = old.read_bytes()
    monkeypatch.setattr(ds, "_write", failing_write)
    with pytest.raises(RuntimeError):
        save_demonstrations(old, demos, force=True)
    assert old.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["old.h5"]


def test_save_into_missing_directory(demos: Demonstrations, tmp_path: Path) -> None:
    with pytest.raises(TeamGailError, match="does not exist"):
        save_demonstrations(tmp_path / "nope" / "d.h5", demos)


def _replace(name: str, fn: Callable[[np.ndarray], np.ndarray]) -> Callable[[h5py.File], None]:
    def mutate(f: h5py.File) -> None:
        data = fn(f[name][()])
        del f[name]
        f.create_dataset(name, data=data)

    return mutate


def _set(idx: int | tuple[int, ...], value: float) -> Callable[[np.ndarray], np.ndarray]:
    def fn(x: np.ndarray) -> np.ndarray:
        x = x.copy()
        x[idx] = value
        return x

    return fn


def _attr(name: str, value: object) -> Callable[[h5py.File], None]:
    def mutate(f: h5py.File) -> None:
        f.attrs[name] = value

    return mutate


def _delete(name: str) -> Callable[[h5py.File], None]:
    def mutate(f: h5py.File) -> None:
        if name in f:
            del f[name]
        else:
            del f.attrs[name]

    return mutate


def _flag_not_at_end(f: h5py.File) -> None:
    _replace("steps/terminated", _set(int(f["episodes/starts"][1]) - 2, 1))(f)


def _both_flags(f: h5py.File) -> None:
    end = int(f["episodes/lengths"][0]) - 1
    _replace("steps/terminated", _set(end, 1))(f)
    _replace("steps/truncated", _set(end, 1))(f)


def _open_end(f: h5py.File) -> None:
    end = int(f["episodes/lengths"][0]) - 1
    _replace("steps/terminated", _set(end, 0))(f)
    _replace("steps/truncated", _set(end, 0))(f)


def _external_link(f: h5py.File) -> None:
    del f["agents/predator_0/obs"]
    f["agents/predator_0/obs"] = h5py.ExternalLink("/etc/passwd", "/x")


BAD_FILES: dict[str, tuple[Callable[[h5py.File], None], str]] = {
    "missing dataset": (_delete("agents/predator_0/actions"), "agents/predator_0/actions is missing"),
    "missing group": (_delete("episodes"), "group episodes is missing"),
    "missing agent group": (_delete("agents/predator_2"), "agents/predator_2 is missing"),
    "newer version": (_attr("schema_version", 2), "schema version 2 is newer"),
    "unknown version": (_attr("schema_version", 0), "unknown schema version 0"),
    "version not an int": (_attr("schema_version", "1"), "schema_version"),
    "no version": (_delete("schema_version"), "no schema_version attribute"),
    "wrong format": (_attr("format", "other"), "format attribute"),
    "bad json": (_attr("agent_ids", "[predator_0"), "agent_ids is not valid JSON"),
    "agent list too long": (_attr("agent_ids", '["predator_0","predator_1","predator_2","x"]'), "4 agents"),
    "nan obs": (_replace("agents/predator_1/obs", _set((3, 0), np.nan)), "obs of predator_1 has NaN"),
    "inf reward": (_replace("agents/predator_0/rewards", _set(0, np.inf)), "rewards of predator_0 has NaN"),
    "nan final obs": (_replace("agents/predator_2/final_obs", _set((0, 1), np.nan)), "final_obs of predator_2"),
    "action too large": (_replace("agents/predator_2/actions", _set(4, 5)), "action 5 outside [0, 5)"),
    "negative action": (_replace("agents/predator_0/actions", _set(0, -1)), "action -1 outside [0, 5)"),
    "agent T differs": (_replace("agents/predator_1/obs", lambda x: x[:-1]), "obs of predator_1 has shape"),
    "lengths don't sum": (_replace("episodes/lengths", _set(0, 3)), "sum to"),
    "starts don't tile": (_replace("episodes/starts", _set(1, 1)), "do not tile"),
    "episode count differs": (_replace("episodes/lengths", lambda x: x[:-1]), "episode_lengths has shape"),
    "flag not at end": (_flag_not_at_end, "is not an episode's last step"),
    "both flags": (_both_flags, "both terminated and truncated"),
    "episode end unmarked": (_open_end, "is not marked done"),
    "flag value 2": (_replace("steps/truncated", _set(0, 2)), "only 0 and 1"),
    "actions as float": (_replace("agents/predator_0/actions", lambda x: x.astype(np.float32)), "dtype float32"),
    "obs as float64": (_replace("agents/predator_0/obs", lambda x: x.astype(np.float64)), "dtype float64"),
    "obs flattened": (_replace("agents/predator_0/obs", lambda x: x.ravel()), "obs of predator_0 has shape"),
    "string dataset": (_replace("episodes/starts", lambda x: np.array([b"a"])), "non-numeric dtype"),
    "external link": (_external_link, "is a link"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_malformed_file_is_one_clear_error(case: str, good_file: Path, tmp_path: Path) -> None:
    mutate, expected = BAD_FILES[case]
    path = _copy(good_file, tmp_path)
    with h5py.File(path, "r+") as f:
        mutate(f)
    ds._seal(path)  # as if a buggy writer had produced (and sealed) it, so validation, not the checksum, must catch it
    assert expected in _load_error(path)


def test_truncated_file(good_file: Path, tmp_path: Path) -> None:
    path = _copy(good_file, tmp_path)
    data = path.read_bytes()
    for keep in (len(data) // 2, len(data) - 1, 600, 200):
        path.write_bytes(data[:keep])
        assert f"it has {keep} bytes but was written with {len(data)}" in _load_error(path)


@pytest.mark.parametrize("where", ["data", "header", "superblock"])
def test_flipped_byte_fails_checksum(where: str, good_file: Path, tmp_path: Path) -> None:
    path = _copy(good_file, tmp_path)
    with h5py.File(path, "r") as f:
        data_offset = f["agents/predator_0/obs"].id.get_chunk_info(0).byte_offset
    offset = {"data": data_offset + 3, "header": 300, "superblock": 512 + 9}[where]
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0x10
    path.write_bytes(bytes(raw))
    assert "checksum mismatch" in _load_error(path)


def test_unsealed_plain_hdf5_is_still_validated(demos: Demonstrations, tmp_path: Path) -> None:
    """A file written by other tools (no teamgail header) loads when it follows the schema."""
    path = tmp_path / "plain.h5"
    with h5py.File(path, "w") as f:
        ds._write(f, demos)
    assert load_demonstrations(path).equals(demos)
    with h5py.File(path, "r+") as f:
        f["agents/predator_0/actions"][0] = 9
    assert "action 9 outside [0, 5)" in _load_error(path)


def test_not_hdf5_inputs(tmp_path: Path) -> None:
    junk = tmp_path / "junk.h5"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    assert "not an HDF5 file" in _load_error(junk)
    text = tmp_path / "notes.txt"
    text.write_text("episode,reward\n1,0.5\n")
    assert "not an HDF5 file" in _load_error(text)
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    assert "not an HDF5 file" in _load_error(empty)
    assert "is a directory" in _load_error(tmp_path)
    assert "does not exist" in _load_error(tmp_path / "missing.h5")


def test_plain_hdf5_without_schema(tmp_path: Path) -> None:
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)
    assert "no schema_version attribute" in _load_error(path)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root reads any file")
def test_unreadable_file(good_file: Path, tmp_path: Path) -> None:
    path = _copy(good_file, tmp_path)
    path.chmod(0)
    try:
        assert "cannot be read" in _load_error(path)
    finally:
        path.chmod(0o600)


def test_spec_mismatch(good_file: Path) -> None:
    assert "for env 'pp-5x5', not 'pp-10x10'" in _load_error(good_file, make_env("pp-10x10").spec)
    big = TeamSpec("pp-5x5", (AgentClass("predator", 4, 5, 0, ("a", "b", "c")),), 5, 20)
    assert "agent ids" in _load_error(good_file, big)
    wide = TeamSpec("pp-5x5", (AgentClass("predator", 3, 5, 1, ("a", "b", "c")),), 5, 20)
    assert "observation sizes [5, 5, 5] differ" in _load_error(good_file, wide)
    six = TeamSpec("pp-5x5", (AgentClass("predator", 3, 6, 0, ("a", "b", "c")),), 5, 20)
    assert "action counts [5, 5, 5] differ" in _load_error(good_file, six)


def test_in_memory_validation(demos: Demonstrations) -> None:
    validate_demonstrations(demos, make_env("pp-5x5").spec)
    obs = dict(demos.obs)
    obs["predator_0"] = demos.obs["predator_0"].copy()
    obs["predator_0"][0, 0] = np.nan
    with pytest.raises(DatasetError, match="NaN"):
        dataclasses.replace(demos, obs=obs)
    with pytest.raises(DatasetError, match="dtype int32"):
        dataclasses.replace(demos, episode_lengths=demos.episode_lengths.astype(np.int32))
    with pytest.raises(DatasetError, match="missing agents"):
        dataclasses.replace(demos, rewards={"predator_0": demos.rewards["predator_0"]})
    with pytest.raises(DatasetError, match="not 'pp-10x10'"):
        validate_demonstrations(demos, make_env("pp-10x10").spec)


# --- fuzz ----------------------------------------------------------------------------------------

_FIELDS = ["episodes/starts", "episodes/lengths", "steps/terminated", "steps/truncated"] + [
    f"agents/predator_{i}/{n}" for i in range(3) for n in ("obs", "actions", "rewards", "final_obs")
]
_ATTRS = ["format", "schema_version", "env_id", "expert", "seed", "created", "teamgail_version", *ds._JSON_ATTRS]
_VALUES = st.one_of(
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True),
    st.text(
        st.characters(exclude_characters="\x00", exclude_categories=("Cs",)), max_size=20
    ),  # HDF5 strings cannot hold NUL
    st.sampled_from(["[]", "{}", '["a"]', "[1, 2]", "null", "[[1]]", '{"a": NaN}']),
)


def _mutate_array(x: np.ndarray, draw: st.DataObject) -> np.ndarray:
    kind = draw.draw(st.sampled_from(["value", "dtype", "shape", "empty"]))
    if kind == "dtype":
        return x.astype(draw.draw(st.sampled_from([np.float64, np.int32, np.uint8, np.float16, np.bool_])))
    if kind == "shape":
        return x.reshape(-1)[: draw.draw(st.integers(0, x.size))]
    if kind == "empty":
        return np.zeros((0,) * x.ndim, dtype=x.dtype)
    y = x.copy().reshape(-1)
    if y.size:
        if x.dtype.kind == "f":
            value = st.floats(allow_nan=True, width=32)
        else:
            info = np.iinfo(x.dtype)
            value = st.integers(max(int(info.min), -(2**40)), min(int(info.max), 2**40))
        y[draw.draw(st.integers(0, y.size - 1))] = draw.draw(value)
    return y.reshape(x.shape)


@settings(max_examples=100, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])  # fmt: skip
@given(data=st.data())
def test_fuzzed_files_only_raise_dataset_error(data: st.DataObject, good_file: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = _copy(good_file, Path(tmp))
        how = data.draw(st.sampled_from(["array", "attr", "bytes", "cut"]))
        if how == "array":
            name = data.draw(st.sampled_from(_FIELDS))
            with h5py.File(path, "r+") as f:
                new = _mutate_array(f[name][()], data)
                del f[name]
                f.create_dataset(name, data=new)
            ds._seal(path)
        elif how == "attr":
            with h5py.File(path, "r+") as f:
                f.attrs[data.draw(st.sampled_from(_ATTRS))] = data.draw(_VALUES)
            ds._seal(path)
        else:
            raw = bytearray(path.read_bytes())
            if how == "cut":
                raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
            else:
                for _ in range(data.draw(st.integers(1, 8))):
                    raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
            path.write_bytes(bytes(raw))
        try:
            out = load_demonstrations(path)
        except DatasetError as e:
            assert "\n" not in str(e)
        else:
            validate_demonstrations(out)
