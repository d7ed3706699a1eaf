"""Test looks counted per data set (issue 31 item 3): every model, checkpoint, command and cache folder
of one cache key adds to one count, shown beside the figure."""

from __future__ import annotations

import json

from conftest import synthetic_highway
from ded.cli import main
from ded.data.cache import TEST_LOG, TrajectoryCache, prepare
from ded.evaluation.looks import looks_so_far


def test_looks_add_up_over_models_commands_and_cache_folders(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("DED_TEST_LOG", str(tmp_path / "looks.json"))
    source = tmp_path / "highway.txt"
    source.write_text("\n".join(synthetic_highway(n_vehicles=20, frames=320)) + "\n")
    prepare([source], tmp_path / "one")
    (tmp_path / "one" / TEST_LOG).write_text(json.dumps({"cv": 3}))  # a folder's count of before the log
    prepare([source], tmp_path / "two")  # the same data in another folder: the same key
    key = TrajectoryCache.open(tmp_path / "one").meta["key"]
    assert TrajectoryCache.open(tmp_path / "two").meta["key"] == key
    base = ["--split", "test", "--bootstrap", "20"]
    assert main(["evaluate", "--model", "cv", "--data", str(tmp_path / "one"), *base,
                 "--json", str(tmp_path / "cv.json"), "--export", str(tmp_path / "cv.parquet")]) == 0
    first = json.loads((tmp_path / "cv.json").read_text())
    assert first["test_looks"] == {"cache_key": key, "data_set": 4, "model": 4, "log": str(tmp_path / "looks.json")}
    assert f"test looks at this data set (cache key {key}): 4 in all" in capsys.readouterr().out
    assert main(["evaluate", "--model", "cv-kalman", "--data", str(tmp_path / "two"), *base,
                 "--json", str(tmp_path / "kalman.json")]) == 0
    kalman = json.loads((tmp_path / "kalman.json").read_text())
    assert kalman["test_looks"]["data_set"] == 5 and kalman["test_looks"]["model"] == 1
    assert main(["score", str(tmp_path / "cv.parquet"), "--data", str(tmp_path / "two"), *base]) == 0
    assert main(["compare", str(tmp_path / "cv.parquet"), str(tmp_path / "kalman.json"), "--data",
                 str(tmp_path / "two"), *base, "--min-vehicles", "1"]) == 0
    assert "test looks at this data set so far: 7" in capsys.readouterr().out
    # val is no look; the log says which model and command looked
    assert main(["evaluate", "--model", "cv", "--data", str(tmp_path / "one"), "--split", "val", "--bootstrap", "20"]) == 0
    assert looks_so_far(key) == 7
    log = json.loads((tmp_path / "looks.json").read_text())[key]
    assert log["by_command"] == {"evaluate": 2, "score": 1, "compare": 1}
    assert log["by_model"][str((tmp_path / "cv.parquet").resolve())] == 2 and log["by_model"]["cv"] == 4
    assert log["data_files"] == [str(source.resolve())] and log["split_rule"] == "paper"
    # other data (another split rule): another key, its own count
    prepare([source], tmp_path / "three", split_rule="cslstm")
    assert main(["evaluate", "--model", "cv", "--data", str(tmp_path / "three"), *base,
                 "--json", str(tmp_path / "other.json")]) == 0
    assert json.loads((tmp_path / "other.json").read_text())["test_looks"]["data_set"] == 1


def test_an_unwritable_log_says_so(tmp_path, capsys, monkeypatch, tiny_cache):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("DED_TEST_LOG", str(blocker / "looks.json"))  # under a file: cannot be made
    assert main(["evaluate", "--model", "cv", "--data", str(tiny_cache.root), "--split", "test", "--bootstrap", "20",
                 "--json", str(tmp_path / "cv.json")]) == 0
    assert "test looks at this data set: not counted" in capsys.readouterr().out
    result = json.loads((tmp_path / "cv.json").read_text())
    assert result["test_looks"] is None and result["test_evaluations"] is None
