"""The checkpoint format: format 2 at the top level, format 1 (commit c8276d5) still loads and scores
exactly as it did, unknown and newer formats are refused with their version."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_contract import small_ded_config

from ded.errors import DedError
from ded.evaluation.evaluate import evaluate
from ded.models.checkpoint import FORMAT_VERSION, load_checkpoint, load_model, save_checkpoint
from ded.models.ded import DED

FIXTURES = Path(__file__).parent / "data" / "checkpoints-c8276d5"
EXPECTED = json.loads((FIXTURES / "expected.json").read_text())
METRICS = ("rmse_m", "rmse_ci95_m", "ade_m", "fde_m", "min_ade_m", "min_fde_m", "k", "mr_2m", "nll", "n_targets",
           "n_vehicles", "n_scenes")


@pytest.mark.parametrize("name", ["ded", "mid", "pecnet"])
def test_a_format_1_checkpoint_scores_as_it_did_at_c8276d5(tiny_cache, name):
    raw = torch.load(FIXTURES / f"{name}.pt", weights_only=True)
    assert raw["format_version"] == 1 and "architecture" not in raw  # really the old layout
    model, payload = load_model(FIXTURES / f"{name}.pt")
    assert payload["format_version"] == FORMAT_VERSION and payload["architecture"] == name
    assert payload["upgraded_from_format"] == 1
    call = EXPECTED[name]["evaluate"]
    result = evaluate(model, tiny_cache, call["partition"], stride=call["stride"], batch_size=call["batch_size"],
                      n_boot=call["n_boot"], seed=call["seed"], sampler=model.sampler_description())
    for key in METRICS:
        expected = EXPECTED[name][key]
        if expected is None:
            assert result[key] is None, key
        else:
            np.testing.assert_allclose(result[key], expected, rtol=1e-6, atol=1e-9, err_msg=key)
    if name != "pecnet":
        assert result["sampler"]["sampler"] == "ddim" and result["sampler"]["S"] == 10


def test_format_2_is_written_with_the_architecture_on_top(tmp_path):
    model = DED(small_ded_config(variant="variant2"))
    save_checkpoint(tmp_path / "m.pt", "ded", model, {"model": {}, "train": {}})
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    assert payload["format_version"] == 2 and payload["architecture"] == "ded"
    assert payload["model"] == "ded-variant2"
    assert "standardiser.mean" in payload["state_dict"]


@pytest.mark.parametrize("version, message", [(3, "newer than the format 2"), ("x", "'x' is not the format 2")])
def test_unknown_and_newer_formats_are_refused(tmp_path, version, message):
    payload = torch.load(FIXTURES / "pecnet.pt", weights_only=True)
    payload["format_version"] = version
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(DedError, match=message):
        load_checkpoint(tmp_path / "future.pt")
