"""Files from elsewhere never execute code: malicious pickles in checkpoints are refused without running."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch

from teamgail.experiment.checkpoint import CheckpointError, load_checkpoint


class _Payload:
    """Unpickling this object would create ``marker`` — proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (Path.touch, (self.marker,))


def test_malicious_checkpoint_is_refused_without_running(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "checkpoint.pt"
    torch.save({"format": "teamgail-checkpoint", "version": 1, "evil": _Payload(marker)}, path)
    with pytest.raises(CheckpointError, match="refused unsafe content"):
        load_checkpoint(path)
    assert not marker.exists()


def test_raw_pickle_file_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(CheckpointError):
        load_checkpoint(path)
    assert not marker.exists()


@pytest.mark.parametrize("content", [b"", b"garbage" * 10, b"PK\x03\x04" + b"\x00" * 64])
def test_corrupt_checkpoint_one_clear_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match=r"checkpoint .*checkpoint\.pt"):
        load_checkpoint(path)


def test_missing_and_directory(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(CheckpointError, match="is a directory"):
        load_checkpoint(tmp_path)


def test_foreign_torch_file_is_not_a_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "weights.pt"
    torch.save({"w": torch.zeros(3)}, path)
    with pytest.raises(CheckpointError, match="not a teamgail checkpoint"):
        load_checkpoint(path)


def test_a_record_flagged_as_encrypted_is_one_clear_error(tmp_path: Path) -> None:
    # zipfile raises a bare RuntimeError for it (the fuzz test found this flipped flag bit)
    path = tmp_path / "checkpoint.pt"
    torch.save({"format": "teamgail-checkpoint", "version": 1, "w": torch.ones(3)}, path)
    data = bytearray(path.read_bytes())
    entry = data.rfind(b"PK\x01\x02")  # the central directory's last record entry
    data[entry + 8] |= 0x01  # general-purpose flag bit 0: encrypted
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="encrypted records"):
        load_checkpoint(path)
