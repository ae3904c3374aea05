"""Bad input on every CLI command and every config field: exit 2, one stderr line naming the problem, nothing written.

Each case (sweep and plot too) runs ``teamgail.cli.main`` in process (30 ms instead of a 2-3 s interpreter start) over a
workspace of good and damaged files; the workspace is hashed before and after, so a case that
creates or overwrites anything fails. Training itself is replaced by a tripwire: a bad value
that reached the training loop is a test failure, not a slow run. Read-only and unreadable paths
need a non-root user or a read-only mount and are in test_sandbox.py.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import struct
import typing
import zipfile
from pathlib import Path
from typing import Any

import pytest
import torch
from reliability_helpers import TINY, assert_one_line_error, run_cli, snapshot

from teamgail.algos.ppo import PPOConfig
from teamgail.data.collect import collect_demonstrations
from teamgail.data.dataset import save_demonstrations
from teamgail.envs.registry import check_env_id
from teamgail.experiment import run as run_mod
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig, to_dict


def flip_inside_a_record(ckpt: bytes) -> bytes:
    """The checkpoint with one bit flipped mid-way through its largest stored record, which its CRC-32 covers.

    (A fixed offset from the end may land in the zip's directory or alignment padding, which no checksum covers,
    and where it lands moves whenever the checkpoint gains an entry.)
    """
    info = max(zipfile.ZipFile(io.BytesIO(ckpt)).infolist(), key=lambda i: i.compress_size)
    # A local file header is 30 bytes, then the name and the extra field, then the record's data.
    name_len, extra_len = struct.unpack("<HH", ckpt[info.header_offset + 26 : info.header_offset + 30])
    at = info.header_offset + 30 + name_len + extra_len + info.compress_size // 2
    return ckpt[:at] + bytes([ckpt[at] ^ 0x01]) + ckpt[at + 1 :]


@pytest.fixture(scope="module")
def ws(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Good files (a pp-5x5 and a pcp-5x5 dataset, a finished run) and damaged copies of them."""
    torch.set_num_threads(1)
    w = tmp_path_factory.mktemp("ws")
    save_demonstrations(w / "pp.h5", collect_demonstrations("pp-5x5", 300, 0))
    save_demonstrations(w / "pcp.h5", collect_demonstrations("pcp-5x5", 300, 0))
    data = (w / "pp.h5").read_bytes()
    (w / "garbage.h5").write_bytes(b"not hdf5 " * 50)
    (w / "empty.h5").write_bytes(b"")
    (w / "truncated.h5").write_bytes(data[: len(data) // 2])
    (w / "flipped.h5").write_bytes(data[:5000] + bytes([data[5000] ^ 0x10]) + data[5001:])
    (w / "dir").mkdir()
    (w / "file.txt").write_text("keep me\n")
    (w / "bad.json").write_text('{"env": "pp-5x5", "num_envs": ')
    (w / "bad.toml").write_text("name = [")
    run_mod.train(dataclasses.replace(TINY, iterations=1), run_dir=w / "run")
    ckpt = (w / "run" / "checkpoint.pt").read_bytes()
    damaged = {
        "run-trunc": ckpt[: len(ckpt) // 2],
        "run-garbage": b"\x00" * 1000,
        "run-flip": flip_inside_a_record(ckpt),
    }
    for name, content in damaged.items():
        shutil.copytree(w / "run", w / name)
        (w / name / "checkpoint.pt").write_bytes(content)
    shutil.copytree(w / "run", w / "run-nockpt")
    (w / "run-nockpt" / "checkpoint.pt").unlink()
    shutil.copytree(w / "run-nockpt", w / "run-ckptdir")
    (w / "run-ckptdir" / "checkpoint.pt").mkdir()
    shutil.copytree(w / "run", w / "run-nobest")
    (w / "run-nobest" / "best.pt").unlink()
    shutil.copytree(w / "run", w / "run-badbest")
    best = (w / "run" / "best.pt").read_bytes()
    (w / "run-badbest" / "best.pt").write_bytes(best[: len(best) // 2])
    shutil.copytree(w / "run", w / "run-badcfg")
    (w / "run-badcfg" / "config.json").write_text('{"env": ')
    shutil.copytree(w / "run", w / "run-othercfg")  # a config whose network does not match the checkpoint
    cfg = json.loads((w / "run" / "config.json").read_text())
    cfg["model"]["hidden"] = cfg["model"]["critic_hidden"] = 16
    (w / "run-othercfg" / "config.json").write_text(json.dumps(cfg))
    return w


@pytest.fixture(autouse=True)
def tripwire(monkeypatch: pytest.MonkeyPatch) -> None:
    """A bad input must be refused before any long work starts."""

    def reached(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the bad input reached the long-running work")

    import teamgail.experts.evaluate as expert_eval
    import teamgail.showcase as showcase

    def expert_reached(env_id: str, *args: Any, **kwargs: Any) -> None:
        check_env_id(env_id)  # the real one checks the id first, in no time
        reached()

    monkeypatch.setattr(run_mod, "_loop", reached)
    monkeypatch.setattr(showcase, "run_quickstart", reached)
    monkeypatch.setattr(expert_eval, "evaluate_expert", expert_reached)


FIG2 = str(Path(__file__).resolve().parents[2] / "studies" / "fig2.toml")
TRAIN = ["train", "--env", "pp-5x5", "--iterations", "1", "--num-envs", "16", "--ppo.rollout-steps", "256"]
TRAIN += ["--no-progress", "--out", "{w}/newrun"]

USER_ENV = "examples.speaker_listener:make_env"
LONG = "g" * 256  # one name past NAME_MAX
DEEP = "/".join(["d" * 200] * 21)  # every name legal, the path past PATH_MAX

# (argv with {w} for the workspace, words the one error line must contain)
CASES: list[tuple[list[str], list[str]]] = [
    (["envs", "extra"], ["unrecognized", "extra"]),
    ([], ["expected a command"]),
    (["fly"], ["fly"]),
    (["expert"], ["missing", "env"]),
    (["expert", "pp-7x7"], ["unknown env id", "pp-7x7"]),
    (["expert", "pp-5x5", "--episodes", "0"], ["--episodes"]),
    (["expert", "pp-5x5", "--num-envs", "-1"], ["--num-envs"]),
    (["expert", "pp-5x5", "--seed", "-1"], ["--seed"]),
    (["expert", "pp-5x5", "--episodes", "many"], ["--episodes", "many"]),
    (["demos", "xx-5x5", "--out", "{w}/new.h5"], ["xx-5x5"]),
    (["demos", "pp-5x5"], ["missing", "--out"]),
    (["demos", "pp-5x5", "--out", "{w}/pp.h5"], ["already exists", "--force"]),
    (["demos", "pp-5x5", "--out", "{w}/dir"], ["directory"]),
    (["demos", "pp-5x5", "--out", "{w}/nodir/x.h5"], ["nodir", "does not exist"]),
    (["demos", "pp-5x5", "--out", "{w}/file.txt/x.h5"], ["file.txt", "not a directory"]),
    (["demos", "pp-5x5", "--out", "{w}/new.h5", "--steps", "0"], ["--steps"]),
    (["demos", "pp-5x5", "--out", "{w}/new.h5", "--steps", "-3"], ["--steps"]),
    (["demos", "pp-5x5", "--out", "{w}/new.h5", "--num-envs", "0"], ["--num-envs"]),
    (["demos", "pp-5x5", "--out", "{w}/new.h5", "--seed", "-1"], ["seed"]),
    (["demos", "pp-5x5", "--out", "{w}/new.h5", "--max-steps", "0"], ["max_steps"]),
    (["inspect", "{w}/missing.h5"], ["missing.h5", "does not exist"]),
    (["inspect", "{w}/dir"], ["dir", "directory"]),
    (["inspect", "{w}/garbage.h5"], ["garbage.h5", "not a demonstration file"]),
    (["inspect", "{w}/empty.h5"], ["empty.h5"]),
    (["inspect", "{w}/truncated.h5"], ["truncated.h5", "truncated"]),
    (["inspect", "{w}/flipped.h5"], ["flipped.h5", "corrupt"]),
    (["inspect", "{w}/run/checkpoint.pt"], ["checkpoint.pt", "not a demonstration file"]),
    (["gif", "xx-5x5", "--out", "{w}/x.gif"], ["unknown env id"]),
    (["gif", "pp-5x5", "--out", "{w}/dir"], ["directory"]),
    (["gif", "pp-5x5", "--out", "{w}/file.txt"], ["--force"]),
    (["gif", "pp-5x5", "--out", "{w}/x.gif", "--fps", "0"], ["--fps"]),
    (["gif", "pp-5x5", "--out", "{w}/x.gif", "--seed", "-1"], ["--seed"]),
    (["gif", "pp-5x5", "--out", "{w}/x.gif", "--team", "robots"], ["robots", "--team"]),
    (["quickstart", "--out", "{w}/q", "--iterations", "0"], ["--iterations"]),
    (["quickstart", "--out", "{w}/q", "--episodes", "-1"], ["--episodes"]),
    (["quickstart", "--out", "{w}/q", "--seed", "-1"], ["--seed"]),
    (["quickstart", "--out", "{w}/file.txt"], ["file.txt", "is a file"]),
    ([*TRAIN, "--env", "xx-5x5"], ["unknown env id", "xx-5x5"]),
    ([*TRAIN, "--method", "gail"], ["'gail'", "--method"]),
    ([*TRAIN, "--method", "ours", "--demos", "{w}/pcp.h5"], ["pcp.h5", "pcp-5x5"]),
    ([*TRAIN, "--method", "ours", "--demos", "{w}/missing.h5"], ["missing.h5", "does not exist"]),
    ([*TRAIN, "--method", "ours", "--demos", "{w}/dir"], ["directory"]),
    ([*TRAIN, "--method", "ours", "--demos", "{w}/garbage.h5"], ["garbage.h5"]),
    ([*TRAIN, "--method", "ours", "--demos", "{w}/truncated.h5"], ["truncated.h5", "truncated"]),
    ([*TRAIN, "--method", "ours", "--demos", "{w}/flipped.h5"], ["flipped.h5", "corrupt"]),
    ([*TRAIN, "--out", "{w}/file.txt"], ["file.txt"]),
    ([*TRAIN, "--out", "{w}/run"], ["already holds a run"]),
    ([*TRAIN, "--seed", "-1"], ["seed"]),
    ([*TRAIN, "--seed", str(2**64)], ["seed"]),
    ([*TRAIN, "--num-envs", "abc"], ["--num-envs", "abc"]),
    ([*TRAIN, "--ppo.lr"], ["--ppo.lr"]),
    ([*TRAIN, "--bogus", "1"], ["unrecognized", "--bogus"]),
    (["train", "--resume", "{w}/missing"], ["missing", "does not exist"]),
    (["train", "--resume", "{w}/file.txt"], ["not a directory"]),
    (["train", "--resume", "{w}/dir"], ["no config.json"]),
    (["train", "--resume", "{w}/run-trunc"], ["checkpoint", "truncated"]),
    (["train", "--resume", "{w}/run-garbage"], ["checkpoint", "corrupt"]),
    (["train", "--resume", "{w}/run-flip"], ["checkpoint", "CRC"]),
    (["train", "--resume", "{w}/run-ckptdir"], ["directory"]),
    (["train", "--resume", "{w}/run-badcfg"], ["config.json", "not valid JSON"]),
    (["train", "--resume", "{w}/run-othercfg"], ["checkpoint", "this run"]),
    (["train", "--config", "{w}/missing.json"], ["missing.json"]),
    (["train", "--config", "{w}/dir"], ["dir"]),
    (["train", "--config", "{w}/bad.json"], ["bad.json", "not valid JSON"]),
    (["train", "--config", "{w}/pp.h5"], ["pp.h5"]),
    (["eval", "{w}/missing"], ["does not exist"]),
    (["eval", "{w}/file.txt"], ["is a file"]),
    (["eval", "{w}/dir"], ["config.json"]),
    (["eval", "{w}/run-trunc"], ["checkpoint", "truncated"]),
    (["eval", "{w}/run-flip"], ["checkpoint", "CRC"]),
    (["eval", "{w}/run-nockpt"], ["checkpoint", "does not exist"]),
    (["eval", "{w}/run-ckptdir"], ["directory"]),
    (["eval", "{w}/run-badcfg"], ["not valid JSON"]),
    (["eval", "{w}/run-othercfg"], ["does not match"]),
    (["eval", "{w}/run", "--episodes", "0"], ["--episodes"]),
    (["eval", "{w}/run", "--seed", "-1"], ["--seed"]),
    (["eval", "{w}/run", "--checkpoint", "worst"], ["worst", "--checkpoint"]),
    (["eval", "{w}/run-nobest", "--checkpoint", "best"], ["has no best.pt", "latest"]),
    (["eval", "{w}/run-badbest", "--checkpoint", "best"], ["best.pt", "truncated"]),
    (["render", "{w}/run-nobest", "--out", "{w}/x.gif", "--checkpoint", "best"], ["has no best.pt"]),
    (["render", "{w}/missing", "--out", "{w}/x.gif"], ["does not exist"]),
    (["render", "{w}/run-garbage", "--out", "{w}/x.gif"], ["checkpoint", "corrupt"]),
    (["render", "{w}/run-othercfg", "--out", "{w}/x.gif"], ["does not match"]),
    (["render", "{w}/run", "--out", "{w}/dir"], ["directory"]),
    (["render", "{w}/run", "--out", "{w}/file.txt"], ["--force"]),
    (["render", "{w}/run", "--out", "{w}/x.gif", "--fps", "0"], ["--fps"]),
    (["sweep", "{w}/missing.toml"], ["missing.toml"]),
    (["sweep", "{w}/dir"], ["dir"]),
    (["sweep", "{w}/bad.toml"], ["bad.toml", "TOML"]),
    (["sweep", "{w}/bad.toml", "--backend", "slurm"], ["slurm", "--backend"]),
    (["sweep", FIG2, "--results", "{w}/res", "--only", "variant=nope"], ["variant=nope", "one of"]),
    (["sweep", FIG2, "--results", "{w}/res", "--only", "colour=red"], ["colour", "known"]),
    (["sweep", FIG2, "--results", "{w}/res", "--only", "seed"], ["KEY=VALUE"]),
    (["plot", "{w}/missing"], ["missing", "does not exist"]),
    (["plot"], ["results directory"]),
    (["plot", "{w}/dir", "{w}/dir"], ["--out"]),
    # every refusal of train comes before its run directory, config.json or demo cache is written
    ([*TRAIN, "--method", "rl", "--demos", "{w}/pp.h5"], ["ignore --demos", "--imitation.bc"]),
    ([*TRAIN, "--env", USER_ENV, "--method", "ours"], ["no built-in expert", "--demos"]),
    ([*TRAIN, "--env", "no_such_pkg_xyz:make", "--method", "ours"], ["No module named 'no_such_pkg_xyz'"]),
    (["train", "--resume", "{w}/run", "--iterations", "0"], ["--iterations", "positive"]),
    (["expert", USER_ENV, "--episodes", "5"], ["no built-in expert", "--expert"]),
    (["gif", USER_ENV, "--out", "{w}/x.gif"], ["no built-in expert", "--expert"]),
    (["demos", "pp-7x7", "--out", "{w}/new.h5"], ["unknown env id", "pp-7x7"]),
    # names past the file system's limits: one line, exit 2
    (["gif", "pp-5x5", "--out", "{w}/" + LONG + ".gif"], ["file name too long"]),
    (["demos", "pp-5x5", "--out", "{w}/" + LONG + ".h5"], ["file name too long"]),
    (["eval", "{w}/" + LONG], ["file name too long"]),
    (["render", "{w}/run", "--out", "{w}/" + LONG + ".gif"], ["file name too long"]),
    ([*TRAIN, "--out", "{w}/" + LONG], ["file name too long"]),
    (["inspect", "{w}/" + DEEP], ["file name too long"]),
]


@pytest.mark.skipif(torch.cuda.is_available(), reason="an accelerator is present")
def test_device_cuda_without_an_accelerator_is_refused_before_anything_is_written(ws: Path) -> None:
    before = snapshot(ws)
    argv = [a.format(w=ws) for a in TRAIN]
    assert_one_line_error(run_cli(*argv, "--device", "cuda"), "--device cuda needs an accelerator", "--device cpu")
    sweep = ["sweep", FIG2, "--results", f"{ws}/res", "--device", "cuda"]
    assert_one_line_error(run_cli(*sweep), "--device cuda needs an accelerator")
    assert snapshot(ws) == before


@pytest.mark.parametrize(("argv", "needles"), CASES, ids=[" ".join(a[:3]) for a, _ in CASES])
def test_bad_input_one_line_and_nothing_written(ws: Path, argv: list[str], needles: list[str]) -> None:
    before = snapshot(ws)
    assert_one_line_error(run_cli(*(a.format(w=ws) for a in argv)), *needles)
    assert snapshot(ws) == before


def _bad_field_values() -> list[tuple[str, str, str]]:
    """(flag, value, method) for every numeric config field: NaN/±inf/negative floats, zero/negative ints."""
    out = []
    groups: list[tuple[str, type]] = [("", TrainConfig), ("model.", ModelConfig), ("ppo.", PPOConfig)]
    groups.append(("imitation.", ImitationConfig))
    for prefix, cls in groups:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            kind = {int, float} & set(typing.get_args(hints[f.name]) or (hints[f.name],))
            method = "ours" if prefix == "imitation." else "rl"  # rl ignores the imitation fields
            flag = "--" + prefix + f.name.replace("_", "-")
            if float in kind:
                out += [(flag, v, method) for v in ("nan", "inf", "-inf", "-1")]
            elif int in kind:
                out += [(flag, v, method) for v in ("-1", "0") if not (v == "0" and "seed" in f.name)]
    return out


BAD_FIELDS = _bad_field_values()


def test_every_numeric_field_is_covered() -> None:
    flags = {flag for flag, _, _ in BAD_FIELDS}
    assert {"--ppo.lr", "--imitation.disc-lr", "--seed", "--model.hidden", "--num-envs"} <= flags
    assert len(flags) >= 30


@pytest.mark.parametrize(("flag", "value", "method"), BAD_FIELDS, ids=[f"{f}={v}" for f, v, _ in BAD_FIELDS])
def test_bad_config_value_is_refused(ws: Path, flag: str, value: str, method: str) -> None:
    argv = [a.format(w=ws) for a in TRAIN] + ["--method", method, flag, value]
    name = flag[2:].replace("-", "_")
    line = assert_one_line_error(run_cli(*argv))
    assert name.split(".")[-1] in line or flag in line, line
    assert not (ws / "newrun").exists()


def test_saved_config_with_bad_value_is_refused_on_resume(ws: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(ws / "run", run)
    cfg = to_dict(TINY)
    cfg["ppo"]["lr"] = float("nan")
    (run / "config.json").write_text(json.dumps(cfg))  # json writes the non-standard token NaN
    before = snapshot(run)
    assert_one_line_error(run_cli("train", "--resume", run), "ppo.lr", "nan")
    assert snapshot(run) == before
