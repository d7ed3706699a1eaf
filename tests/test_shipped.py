"""The models shipped in the package: each loads, scores what its card says and names no path of the
machine that made it; the default one (DED with the road context) predicts, beats constant velocity
at 5 s on real and simulated data, and was pretrained on no recording that the demo or these tests
call unseen; the other (the paper's DED) is what ONNX export takes by default."""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

import pandas as pd
import pytest
import torch

from conftest import synthetic_highway
from ded.cli import build_parser, main
from ded.data.cache import TrajectoryCache, prepare
from ded.data.seeds import EVALUATION_SEED_START, is_evaluation_seed, parse_simulated_name
from ded.evaluation.evaluate import evaluate
from ded.evaluation.untrained import build_untrained
from ded.models.checkpoint import FORMAT_VERSION, load_checkpoint, load_model
from ded.models.shipped import (
    EXPORTABLE_NAME,
    SHIPPED_NAME,
    SHIPPED_NAMES,
    path_like_strings,
    pretraining_seeds,
    shipped_card,
    shipped_checkpoint,
)

UNSEEN_SEED = 1001  # the "fresh simulation" below: a seed kept for evaluation, never pretrained on
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


ARCHITECTURES = {SHIPPED_NAME: "ded-ahead", EXPORTABLE_NAME: "ded"}


@pytest.fixture(scope="module")
def shipped():
    return load_model(shipped_checkpoint())


@pytest.fixture(scope="module")
def partial_cache(partial_csv, tmp_path_factory):
    folder = tmp_path_factory.mktemp("partial")
    prepare([partial_csv], folder / "cache")
    return TrajectoryCache.open(folder / "cache")


def ship_model():
    spec = importlib.util.spec_from_file_location("ship_model_benchmark", BENCHMARKS / "ship_model.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_it_loads_is_small_and_scores_its_cards_figure(name, partial_cache):
    """The card's check figure (the real test partition at anchor stride 20, DDIM with noise keyed
    per prediction) re-derived from the shipped weights: other weights, or another sampler, move it."""
    model, payload = load_model(shipped_checkpoint(name))
    assert payload["architecture"] == ARCHITECTURES[name] and payload["format_version"] == FORMAT_VERSION
    assert shipped_checkpoint(name).stat().st_size <= 5 * 1024 * 1024
    card = shipped_card(name)
    assert card["name"] == name and card["architecture"] == ARCHITECTURES[name]
    assert card["made_by"] and card["trained_at_commit"] == payload["git_commit"]
    assert card["bytes"] == shipped_checkpoint(name).stat().st_size
    check = card["scores"]["check"]
    assert check["data"] == partial_cache.recording_names
    result = evaluate(model, partial_cache, partition=check["partition"], stride=check["anchor_stride"], n_boot=50)
    assert (result["n_targets"], result["n_vehicles"]) == (check["n_targets"], check["n_vehicles"])
    assert result["rmse_m"] == pytest.approx(check["rmse_m"], abs=2e-3)
    assert result["nll"] == pytest.approx(check["nll"], abs=2e-3)
    # and the figure sits where the card's stride-1 test figure puts it (every anchor, the same vehicles)
    low, high = card["scores"]["real_test"]["model"]["rmse_ci95_m"][-1]
    assert low < result["rmse_m"][-1] < high


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_the_card_and_the_checkpoint_name_no_path_of_the_machine_that_made_them(name):
    card = shipped_card(name)
    assert path_like_strings(card) == []
    metadata = {key: value for key, value in load_checkpoint(shipped_checkpoint(name)).items() if key != "state_dict"}
    assert path_like_strings(metadata) == []
    data_files = [card["trained"]["data_files"], metadata["train"]["data_files"]]
    for files in data_files:
        assert [f["name"] for f in files] == ["us101-0750am-0805am-partial.csv"]
        assert all(len(f["sha256"]) == 64 for f in files)
    for recording in card["pretraining"]["recordings"]:
        assert recording["file"]["name"].endswith(".txt") and len(recording["file"]["sha256"]) == 64
    assert path_like_strings({"a": ["x", {"b": "/abs/file.csv"}]}) == ["/abs/file.csv"]
    assert path_like_strings({"run/best.pt": 1, "c": "~x", "d": "C:\\data"}) == ["run/best.pt", "~x", "C:\\data"]


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_the_real_data_file_is_the_one_the_card_names(name, partial_csv):
    (record,) = shipped_card(name)["trained"]["data_files"]
    assert record["name"] == partial_csv.name
    assert hashlib.sha256(partial_csv.read_bytes()).hexdigest() == record["sha256"]


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_no_unseen_recording_shares_a_seed_with_the_pretraining(name):
    """The demo's simulation and this file's fresh one use seeds kept for evaluation, and the card's
    pretraining recordings (a structured list, every one simulated) use none of them."""
    card = shipped_card(name)
    recordings = card["pretraining"]["recordings"]
    assert recordings and {"scenario", "scenario_version", "seed", "demand", "recording", "minutes"} <= set(recordings[0])
    seeds = pretraining_seeds(card)
    assert not any(is_evaluation_seed(seed) for seed in seeds)
    demo_seed = build_parser().parse_args(["demo"]).seed
    for unseen in (demo_seed, UNSEEN_SEED):
        assert is_evaluation_seed(unseen) and unseen not in seeds
    assert pretraining_seeds({"pretraining": {"recordings": [{"seed": demo_seed}]}}) == {demo_seed}  # it can fail


def test_it_beats_cv_on_the_real_test_partition(shipped, partial_cache):
    model, _ = shipped
    cache = partial_cache
    ours = evaluate(model, cache, partition="test", stride=1, n_boot=50)
    cv = evaluate(build_untrained("cv", cache), cache, partition="test", stride=1, n_boot=50)
    assert ours["n_targets"] == cv["n_targets"] == 28_994
    assert ours["rmse_m"][-1] < cv["rmse_m"][-1]
    assert ours["nll"] < 3.35  # CV-Kalman's NLL on the same targets (docs/results.md)


def test_it_beats_cv_on_a_seeded_simulated_set(shipped, tmp_path):
    pytest.importorskip("sumo", reason="the sim extra (eclipse-sumo) is not installed")
    model, _ = shipped
    assert main(["simulate", "--out", str(tmp_path / "sim"), "--minutes", "3", "--seed", str(UNSEEN_SEED)]) == 0
    prepare(sorted((tmp_path / "sim").glob("*.txt")), tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    ours = evaluate(model, cache, partition="all", stride=5, n_boot=50)
    cv = evaluate(build_untrained("cv", cache), cache, partition="all", stride=5, n_boot=50)
    assert ours["n_targets"] >= 2000
    assert ours["rmse_m"][-1] < cv["rmse_m"][-1]


def test_predict_and_replay_use_it_when_no_checkpoint_is_given(head_txt, tmp_path, capsys):
    out = tmp_path / "preds.parquet"
    assert main(["predict", str(head_txt), "--out", str(out), "--stride", "100"]) == 0
    rows = pd.read_parquet(out)
    assert rows["mode"].nunique() == 6 and len(rows) > 1000
    assert main(["replay", str(head_txt), "--start", "400", "--seconds", "1", "--every", "5"]) == 0
    assert "latency per frame" in capsys.readouterr().out


def test_ship_model_writes_names_and_sha256_and_refuses_an_evaluation_seed(tmp_path):
    """benchmarks/ship_model.py: the pretraining list from a cache of simulated recordings (name,
    seed, minutes, sha256), a training record without paths, and no pretraining on a kept seed."""
    ship = ship_model()
    lines = "\n".join(synthetic_highway(n_vehicles=8, frames=1200)) + "\n"
    seen = tmp_path / "us101-like-v2-seed7-demand0.9-rec1.txt"
    seen.write_text(lines)
    prepare([seen], tmp_path / "train-cache")
    record = ship.pretraining_record(TrajectoryCache.open(tmp_path / "train-cache"))
    (entry,) = record["recordings"]
    assert {k: entry[k] for k in ("scenario", "scenario_version", "seed", "demand", "recording", "minutes")} == \
        {"scenario": "us101-like", "scenario_version": 2, "seed": 7, "demand": 0.9, "recording": 1, "minutes": 2.0}
    assert entry["file"] == {"name": seen.name, "sha256": hashlib.sha256(seen.read_bytes()).hexdigest()}
    train = ship.portable_train_record({"data_files": [str(seen)], "init_from": str(tmp_path / "gone" / "best.pt"),
                                        "endpoint_statistics": {"from_checkpoint": "run/best.pt", "mean": [0, 1]}})
    assert path_like_strings(train) == []
    assert train["init_from"] == {"name": "best.pt", "sha256": None}
    kept = tmp_path / f"us101-like-v2-seed{EVALUATION_SEED_START}-rec0.txt"
    kept.write_text(lines)
    prepare([kept], tmp_path / "eval-cache")
    with pytest.raises(SystemExit, match="kept for evaluation"):
        ship.pretraining_record(TrajectoryCache.open(tmp_path / "eval-cache"))
    assert parse_simulated_name(kept.stem).seed == EVALUATION_SEED_START


def test_ship_model_rewrites_the_checkpoint_with_the_same_weights(tmp_path):
    ship = ship_model()
    payload = ship.portable_checkpoint(shipped_checkpoint(), tmp_path / "copy.pt")
    original = load_checkpoint(shipped_checkpoint())
    assert payload["state_dict"].keys() == original["state_dict"].keys()
    assert all(torch.equal(payload["state_dict"][k], original["state_dict"][k]) for k in original["state_dict"])
    assert payload["train"] == ship.portable_train_record(original["train"])
    others = [json.dumps({k: v for k, v in p.items() if k not in ("state_dict", "train")}, sort_keys=True)
              for p in (payload, original)]
    assert others[0] == others[1]  # the commit and version that trained it are kept


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_the_card_says_the_model_saw_us101_only(name):
    card = shipped_card(name)
    assert card["trained_on"].startswith("US-101 only")
    assert all("us101" in f["name"].lower() or "us-101" in f["name"].lower()
               for f in card["trained"]["data_files"])


def test_the_default_is_the_road_context_model_and_onnx_export_takes_the_other(tmp_path, capsys):
    """predict, replay, evaluate and the Predictor default to ded-ahead-us101; `ded export-model` with
    no checkpoint exports ded-us101, since a road-context model cannot be exported (and says why)."""
    pytest.importorskip("onnx")
    from ded.deploy.onnx_export import export_onnx

    assert shipped_checkpoint().name == f"{SHIPPED_NAME}.pt" and SHIPPED_NAME == "ded-ahead-us101"
    default, _ = load_model(shipped_checkpoint())
    assert default.config.road_context
    with pytest.raises(Exception, match="road context"):
        export_onnx(default, tmp_path / "refused.onnx")
    assert main(["export-model", "--out", str(tmp_path / "ded.onnx")]) == 0
    assert (tmp_path / "ded.onnx").is_file()


@pytest.mark.parametrize("name", SHIPPED_NAMES)
def test_the_card_records_the_exact_config_and_a_committed_preset_equal_to_it(name):
    """The card's ``config`` is the checkpoint's run config, complete when it was shipped (settings added since,
    at their defaults, are filled in alike on both sides: they change nothing of the shipped model); its
    ``preset`` (committed in ded/configs) resolves to that same config; ``ship_model.py --remake`` re-makes it
    with that preset and the card's steps."""
    from ded.config import load_config, to_dict
    from ded.training.config import resolve_run_config, run_config_schema

    payload = load_checkpoint(shipped_checkpoint(name))
    card = shipped_card(name)
    schema = run_config_schema(payload["architecture"])
    exact = to_dict(load_config(schema, [payload["config"]]))
    assert to_dict(load_config(schema, [card["config"]])) == exact
    assert to_dict(resolve_run_config(payload["architecture"], preset=card["preset"], train_block="real")) == exact
    assert card["preset"] == name and card["recipe"]["finetune"]["max_steps"] == exact["train"]["max_steps"]
    commands = ship_model().remake_commands(name, card)
    assert sum(f"--config {name}" in c for c in commands) == 2  # pretraining and fine-tuning, with the recipe's preset
    assert any(f"--max-steps {card['recipe']['pretrain']['max_steps']}" in c for c in commands)
    assert any(c.startswith("ded prepare us101-0750am-0805am-partial.csv") for c in commands)


def test_a_preset_that_is_not_the_checkpoints_config_is_refused():
    payload = load_checkpoint(shipped_checkpoint(SHIPPED_NAME))
    with pytest.raises(SystemExit, match="road_context_last_second: checkpoint False, preset True"):
        ship_model().recipe_record(payload["architecture"], payload["config"], "ded-ahead-cpu", 3000, None, None)


def test_the_ahead_presets_inherit_from_their_parents():
    """The -ahead presets are their parents with the context on: nothing copied that could drift."""
    from ded.config import load_preset, resolve_config_path

    for child, parent in (("ded-ahead-cpu", "ded-cpu"), ("cslstm-ahead-cpu", "cslstm-cpu")):
        assert f"inherits: {parent}" in resolve_config_path(child).read_text()
        merged, base = load_preset(child)["model"], load_preset(parent)["model"]
        assert {k: v for k, v in merged.items() if not k.startswith("road_context")} == base
        assert merged["road_context"] is True


def test_a_preset_that_inherits_in_a_circle_is_a_clear_error(tmp_path):
    from ded.config import load_preset
    from ded.errors import DedError

    (tmp_path / "a.yaml").write_text(f"inherits: {tmp_path / 'b.yaml'}\nmodel: {{num_modes: 3}}\n")
    (tmp_path / "b.yaml").write_text(f"inherits: {tmp_path / 'a.yaml'}\n")
    with pytest.raises(DedError, match="inherits from itself"):
        load_preset(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("inherits: ded-cpu\nmodel: {num_modes: 3}\n")
    assert load_preset(tmp_path / "c.yaml")["model"]["num_modes"] == 3


def test_rescoring_a_card_keeps_its_weights_and_says_which_code_made_each_score(partial_cache, tmp_path, monkeypatch,
                                                                               head_txt):
    """``ship_model.py --rescore``: the real scores and the check figure made again by this code (here at a
    coarse stride, to be quick), the simulated ones kept with the commit that made them; other data refused."""
    module = ship_model()
    monkeypatch.setattr(module, "WEIGHTS", tmp_path)
    monkeypatch.setattr(module, "_scores", lambda model, cache, partition, stride: {
        "model": {"rmse_m": evaluate(model, cache, partition=partition, stride=200, n_boot=10)["rmse_m"]},
        "data": cache.recording_names, "partition": partition})
    before = shipped_card("ded-us101")
    card = module.rescore_card("ded-us101", partial_cache.root, None)
    written = json.loads((tmp_path / "ded-us101.json").read_text())
    assert written == card and written["sha256"] == before["sha256"] and written["config"] == before["config"]
    assert written["scores"]["sim_test"]["model"] == before["scores"]["sim_test"]["model"]
    assert written["scores"]["sim_test"]["scored_with"] == before["scores"]["sim_test"].get("scored_with",
                                                                                            before["scored_with"])
    for split in ("real_val", "real_test"):
        assert written["scores"][split]["scored_with"] == written["scored_with"]
    assert written["scores"]["check"]["rmse_m"] == pytest.approx(before["scores"]["check"]["rmse_m"], abs=2e-3)
    prepare([head_txt], tmp_path / "head")
    with pytest.raises(SystemExit, match="not the card's real data"):
        module.rescore_card("ded-us101", tmp_path / "head", None)
