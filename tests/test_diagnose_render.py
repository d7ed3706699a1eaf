"""`ded diagnose --json` renders again with `--render` (NaN is null in JSON), and minFDE@K is a mean."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from helpers import small_ded_config

from ded.cli import main
from ded.config import to_dict
from ded.data.scenes import SceneDataset, scene_loader
from ded.evaluation.diagnostics import diagnose, format_diagnostics
from ded.models.checkpoint import save_checkpoint
from ded.models.ded.model import DED
from ded.training.config import RunConfig

LEGACY = Path(__file__).parents[1] / "docs" / "outputs" / "sim-v2-ded-diagnose-test.json"
SWEEP = Path(__file__).parents[1] / "benchmarks" / "out" / "ded-val-sweep-eff.json"


def test_diagnose_json_renders_again(tiny_cache, tmp_path, capsys):
    torch.manual_seed(0)
    model = DED(small_ded_config()).eval()
    save_checkpoint(tmp_path / "d.pt", "ded", model, to_dict(RunConfig(model=model.config)))
    assert main(["diagnose", "--checkpoint", str(tmp_path / "d.pt"), "--data", str(tiny_cache.root),
                 "--split", "all", "--stride", "5", "--json", str(tmp_path / "d.json")]) == 0
    printed = capsys.readouterr().out
    saved = json.loads((tmp_path / "d.json").read_text())
    assert saved["rows"]["ep_nearest_endpoint"]["all"][:4] == [None] * 4  # NaN written as null
    assert main(["diagnose", "--render", str(tmp_path / "d.json")]) == 0
    rendered = capsys.readouterr().out
    assert rendered.strip() and rendered.strip() in printed  # the same table, from the file alone
    # minFDE@K is the mean of the nearest endpoint's distance, not its root mean square
    table = diagnose(model, SceneDataset(tiny_cache, "all", stride=5))
    distances, n = [], 0
    for batch in scene_loader(SceneDataset(tiny_cache, "all", stride=5), batch_size=8):
        mask = batch.target_mask("all")
        if not mask.any():
            continue
        torch.manual_seed(0)
        endpoints = model.scored_proposals(model.encode(batch, mask, noise_seed=0))[0]
        distances.append((endpoints - batch.future[mask][:, None, -1]).norm(dim=-1).min(-1).values)
        n += int(mask.sum())
    d = torch.cat(distances).double()
    assert math.isclose(table["min_fde_m"]["all"], float(d.mean()), rel_tol=1e-3)
    assert math.isclose(table["rows"]["ep_nearest_endpoint"]["all"][-1], float(d.square().mean().sqrt()), rel_tol=1e-3)
    assert table["min_fde_m"]["all"] < table["rows"]["ep_nearest_endpoint"]["all"][-1]
    assert f"minFDE@{model.config.num_modes}" in format_diagnostics(table)


def test_a_json_of_an_earlier_commit_renders_with_the_rows_named_as_they_are(capsys):
    assert main(["diagnose", "--render", str(LEGACY)]) == 0
    out = capsys.readouterr().out
    assert "root mean square at 5 s" in out and "minFDE@6" not in out  # its row was an RMS, named so now
    assert main(["diagnose", "--render", str(LEGACY), "--checkpoint", "x.pt"]) == 2
    assert "give it alone" in capsys.readouterr().err
    assert main(["diagnose", "--render", str(SWEEP.with_name("ded-cost.json"))]) == 2
    assert "is not a `ded diagnose --json` table" in capsys.readouterr().err
    assert main(["diagnose", "--render", str(SWEEP)]) == 0  # nested table
    assert "18,016 (lane change 1,199" in capsys.readouterr().out


def test_diagnose_takes_a_road_context_ded_and_refuses_a_variant(tiny_cache, tmp_path, capsys):
    from dataclasses import replace

    torch.manual_seed(0)
    ahead = DED(replace(small_ded_config(), road_context=True)).eval()
    save_checkpoint(tmp_path / "a.pt", "ded-ahead", ahead, to_dict(RunConfig(model=ahead.config)))
    assert main(["diagnose", "--checkpoint", str(tmp_path / "a.pt"), "--data", str(tiny_cache.root),
                 "--split", "all", "--stride", "10"]) == 0
    assert "the calibrated choice" in capsys.readouterr().out
    variant = DED(small_ded_config(variant="variant2")).eval()
    save_checkpoint(tmp_path / "v.pt", "ded", variant, to_dict(RunConfig(model=variant.config)))
    assert main(["diagnose", "--checkpoint", str(tmp_path / "v.pt"), "--data", str(tiny_cache.root)]) == 2
    assert "need a full DED" in capsys.readouterr().err
