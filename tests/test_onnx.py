"""ONNX export of DED's inference pass: the graph equals the model, and onnxruntime equals the graph."""

from __future__ import annotations

import pytest
import torch
from helpers import build

from ded.cli import main
from ded.config import to_dict
from ded.data.scenes import SceneDataset, scene_loader
from ded.deploy.onnx_export import SceneGraph, check_onnx, export_onnx, min_agents, scene_inputs
from ded.models.checkpoint import save_checkpoint
from ded.models.noise import KeyedNoise, batch_keys
from ded.training.config import RunConfig


@pytest.fixture(scope="module")
def ded_and_batches(tiny_cache):
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    return build("ded:full", batches).eval(), batches


def test_the_scene_graph_is_the_model(ded_and_batches):
    """SceneGraph with the keyed x_T as input gives model.predict's output for every agent of a scene."""
    model, batches = ded_and_batches
    batch = batches[0]
    expected = model.predict(batch, batch.agent_valid, noise_seed=3)
    keys = batch_keys(batch, 3)
    for scene in range(batch.agent_valid.shape[0]):
        valid = batch.agent_valid[scene]
        noise = KeyedNoise(keys[scene][valid]).normal((model.config.diffusion.num_samples, 2), 0)
        with torch.inference_mode():
            mu, probs, sigma, rho = SceneGraph(model)(batch.history[scene][valid], batch.history_valid[scene][valid],
                                                      batch.position[scene][valid], noise)
        torch.testing.assert_close(mu, expected.trajectories[scene][valid], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(probs, expected.probs[scene][valid], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(sigma, expected.sigma[scene][valid], atol=1e-5, rtol=1e-5)


def test_padding_agents_change_nothing(ded_and_batches):
    model, batches = ded_and_batches
    batch = batches[0]
    noise = KeyedNoise(batch_keys(batch, 0)[0][batch.agent_valid[0]]).normal((model.config.diffusion.num_samples, 2), 0)
    plain, n = scene_inputs(batch, 0, noise, 0)
    padded, _ = scene_inputs(batch, 0, noise, n + 7)
    graph = SceneGraph(model)
    with torch.inference_mode():
        a = graph(*(torch.from_numpy(plain[k]) for k in ("history", "history_valid", "position", "noise")))
        b = graph(*(torch.from_numpy(padded[k]) for k in ("history", "history_valid", "position", "noise")))
    assert b[0].shape[0] == n + 7
    for ours, theirs in zip(a, b, strict=True):
        torch.testing.assert_close(ours, theirs[:n], atol=1e-6, rtol=1e-6)


def test_onnxruntime_equals_pytorch(ded_and_batches, tiny_cache, tmp_path):
    pytest.importorskip("onnxruntime")
    model, _ = ded_and_batches
    path = export_onnx(model, tmp_path / "ded.onnx")
    batches = list(scene_loader(SceneDataset(tiny_cache, "test", stride=10, max_scenes=6), batch_size=3))
    check = check_onnx(model, path, batches)
    assert check["scenes"] == 6
    assert check["max_abs_difference"]["trajectories_m"] < 1e-4
    assert check["max_abs_difference"]["probs"] < 1e-4
    assert check["onnx_ms_median"] > 0 and check["torch_ms_median"] > 0
    assert min_agents(model) == model.config.guidance.max_neighbours + 1


def test_export_model_cli(ded_and_batches, tiny_cache, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    model, batches = ded_and_batches
    checkpoint = tmp_path / "ded.pt"
    save_checkpoint(checkpoint, model.name, model, to_dict(RunConfig(model=model.config)), {"train": {}})
    out = tmp_path / "ded.onnx"
    assert main(["export-model", "--checkpoint", str(checkpoint), "--out", str(out), "--check-data",
                 str(tiny_cache.root), "--check-scenes", "4", "--json", str(tmp_path / "check.json")]) == 0
    printed = capsys.readouterr().out
    assert "largest difference" in printed and out.is_file()
    assert main(["export-model", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "x.pt")]) == 2
    assert "--out must end in .onnx" in capsys.readouterr().err
    variant = build("ded:variant2", batches)
    save_checkpoint(tmp_path / "v2.pt", "ded", variant, to_dict(RunConfig(model=variant.config)), {"train": {}})
    assert main(["export-model", "--checkpoint", str(tmp_path / "v2.pt"), "--out", str(tmp_path / "v2.onnx")]) == 2
    assert "needs a full DED" in capsys.readouterr().err


def test_a_road_context_model_is_refused_with_the_reason():
    from ded.deploy.onnx_export import export_onnx
    from ded.errors import DedError
    from ded.models.ded.model import DED
    from ded.models.registry import tiny_config

    model = DED(tiny_config("ded-ahead"))
    with pytest.raises(DedError, match="road context"):
        export_onnx(model, "unused.onnx")


def test_export_model_names_the_road_context_as_the_reason(tmp_path, capsys):
    from ded.cli import main
    from ded.config import to_dict
    from ded.models.checkpoint import save_checkpoint
    from ded.models.ded.model import DED
    from ded.models.registry import tiny_config
    from ded.training.config import RunConfig

    model = DED(tiny_config("ded-ahead"))
    save_checkpoint(tmp_path / "a.pt", "ded-ahead", model, to_dict(RunConfig(model=model.config)))
    assert main(["export-model", "--checkpoint", str(tmp_path / "a.pt"), "--out", str(tmp_path / "a.onnx")]) == 2
    assert "road context" in capsys.readouterr().err and not (tmp_path / "a.onnx").exists()
