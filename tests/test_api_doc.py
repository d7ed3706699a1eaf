"""docs/api.md: every python block runs as written, in order, in a fresh folder."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers import build

from ded.config import to_dict
from ded.data.cache import TrajectoryCache, prepare
from ded.data.scenes import SceneDataset, scene_loader
from ded.models.checkpoint import save_checkpoint
from ded.training.config import RunConfig

API = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def test_every_snippet_of_the_api_page_runs(tmp_path, monkeypatch, head_txt):
    blocks = re.findall(r"```python\n(.*?)```", API.read_text(), flags=re.S)
    assert len(blocks) >= 6
    # the checkpoint the page loads: a small DED, its statistics fitted on the file's train scenes
    prepare([head_txt], tmp_path / "fit")
    batches = list(scene_loader(SceneDataset(TrajectoryCache.open(tmp_path / "fit"), "train", stride=50), batch_size=4))
    model = build("ded:full", batches)
    (tmp_path / "run").mkdir()
    save_checkpoint(tmp_path / "run" / "best.pt", model.name, model, to_dict(RunConfig(model=model.config)), {"train": {}})
    monkeypatch.chdir(tmp_path)
    namespace = {"NGSIM": str(head_txt)}
    for number, block in enumerate(blocks, start=1):
        try:
            exec(compile(block, f"docs/api.md block {number}", "exec"), namespace)
        except Exception as error:  # pragma: no cover - the failure message names the block
            pytest.fail(f"docs/api.md block {number} failed: {error!r}\n{block}")
    for name in ("preds.parquet", "scene.png", "horizon.png"):
        assert (tmp_path / name).is_file(), name
