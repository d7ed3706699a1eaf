"""Values are checked once, where they enter: a bad setting names its key and what is allowed; a full
disk is named as such, and leaves nothing behind."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from ded.cli import main
from ded.errors import DedError
from ded.io import atomic_directory, atomic_path
from ded.training.config import resolve_run_config


@pytest.mark.parametrize(("setting", "message"), [
    ("train.batch_size=0", "train.batch_size must be an integer >= 1, got 0"),
    ("train.learning_rate=-1", "train.learning_rate must be a finite number > 0, got -1.0"),
    ("train.learning_rate=nan", "train.learning_rate must be a finite number > 0, got nan"),
    ("train.weight_decay=inf", "train.weight_decay must be a finite number >= 0, got inf"),
    ("train.threads=-1", "train.threads must be an integer >= 0, got -1"),
    ("train.val_stride=0", "train.val_stride must be an integer >= 1, got 0"),
    ("train.max_minutes=-5", "train.max_minutes must be a finite number >= 0"),
])
def test_bad_train_values_are_named_when_loaded(setting, message, tiny_cache, tmp_path, capsys):
    with pytest.raises(DedError, match=message.replace("(", r"\(").replace(".", r"\.")):
        resolve_run_config("vlstm", overrides=[setting])
    assert main(["train", "--data", str(tiny_cache.root), "--model", "vlstm", "--out", str(tmp_path / "run"),
                 "--set", setting]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_every_shipped_train_block_and_preset_passes_the_checks():
    for name in ("vlstm", "cslstm", "pecnet", "mid", "ded"):
        for block in ("real", "sim", "demo", "full"):
            resolve_run_config(name, train_block=block)


def _short_write(*args, **kwargs):
    raise OSError("210581 requested and 97264 written")  # what numpy's tofile says on a full disk


@pytest.mark.parametrize("failure", [_short_write, OSError(errno.ENOSPC, "No space left on device")])
def test_a_full_disk_is_named_with_its_folder_and_leaves_nothing(failure, tiny_cache, tmp_path, monkeypatch,
                                                                 capsys, write_txt):
    raising = failure if callable(failure) else lambda *a, **k: (_ for _ in ()).throw(failure)
    monkeypatch.setattr(np, "save", raising)
    source = tiny_cache.meta["files"][0]
    assert main(["prepare", source, "--out", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: the file system is full (no space left on the device" in err and "requested" not in err
    assert list(tmp_path.iterdir()) == []  # no cache, no temporary folder
    with pytest.raises(DedError, match="the file system is full"):
        with atomic_path(tmp_path / "f.json") as temporary:
            temporary.write_text("{}")
            raising()
    with pytest.raises(DedError, match="the file system is full"), atomic_directory(tmp_path / "d"):
        raising()
    assert list(tmp_path.iterdir()) == []
    # other write errors are not called a full disk
    with pytest.raises(PermissionError), atomic_path(tmp_path / "g.json"):
        raise PermissionError(errno.EACCES, "Permission denied")
