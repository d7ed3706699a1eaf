"""benchmarks/ded_val_sweep.py in its short form: each row names the sampler it ran at (the model's own,
which ``evaluate`` now records), never null for DED. Checks that it runs, not its numbers."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from helpers import small_ded_config

from ded.config import to_dict
from ded.data.scenes import SceneDataset, scene_loader
from ded.models.checkpoint import save_checkpoint
from ded.models.ded.model import DED
from ded.training.config import RunConfig

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "ded_val_sweep.py"


def test_the_val_sweep_json_names_each_rows_sampler(tiny_cache, tmp_path):
    model = DED(small_ded_config())
    model.fit_statistics(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    save_checkpoint(tmp_path / "ded.pt", "ded", model, to_dict(RunConfig(model=model.config)), {"train": {}})
    spec = importlib.util.spec_from_file_location("ded_val_sweep_benchmark", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "sweep.json"
    module.main([str(tmp_path / "ded.pt"), str(tiny_cache.root), str(out), "--stride", "20", "--settings", "4,2",
                 "3,1", "--sweep-only"])
    rows = json.loads(out.read_text())["sweep"]
    assert [(row["sampler"]["M"], row["sampler"]["S"]) for row in rows] == [(4, 2), (3, 1)]
    assert all(row["sampler"]["sampler"] == "ddim" for row in rows)
