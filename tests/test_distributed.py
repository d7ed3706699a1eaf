"""Training on several processes (issue 12): two CPU processes with gloo through `ded train --devices 2
--strategy ddp`, against one process. The rules are in ``ded.training.distributed``."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace

import pandas as pd
import pytest
import torch

from ded.data.scenes import SceneDataset, ShardSampler, scene_loader
from ded.errors import DedError
from ded.evaluation.metrics import TrajectoryMetrics
from ded.models.checkpoint import load_model
from ded.models.registry import ARCHITECTURES, tiny_config
from ded.training.hardware import Hardware

SMALL = ["--model", "vlstm", "--no-progress", "--accelerator", "cpu",
         "--set", "model.encoder_hidden=16", "--set", "model.decoder_hidden=32", "--set", "model.mse_warmup_steps=4",
         "--set", "train.batch_size=4", "--set", "train.val_every_steps=8", "--set", "train.threads=1",
         "--set", "train.lr_warmup_steps=2", "--set", "train.learning_rate=0.003"]


def _train(cache, out, *extra) -> dict:
    command = [sys.executable, "-m", "ded.cli", "train", "--data", str(cache.root), "--out", str(out), *SMALL, *extra]
    done = subprocess.run(command, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "train-summary.json").read_text())


def _val_curve(out) -> list[float]:
    frames = [pd.read_csv(path) for path in sorted((out / "logs").rglob("metrics.csv"))]
    metrics = pd.concat(frames).dropna(subset=["val_rmse_5s"])
    metrics = metrics[(metrics["step"] + 1) % 8 == 0]  # the validations every 8 steps (not the closing repeat)
    return metrics.sort_values("step")["val_rmse_5s"].tolist()


def test_shards_cover_every_scene_once_and_the_training_shards_are_equal(tiny_cache):
    dataset = SceneDataset(tiny_cache, "val", stride=3)
    shares = [list(ShardSampler(len(dataset), rank, 3)) for rank in range(3)]
    assert sorted(i for share in shares for i in share) == list(range(len(dataset)))
    train = SceneDataset(tiny_cache, "train", stride=3)
    sizes = {len(scene_loader(train, batch_size=2, shuffle=True, shard=(rank, 2)).sampler) for rank in range(2)}
    assert len(sizes) == 1 and sizes.pop() == len(train) // 2
    with pytest.raises(DedError, match="rank 2"):
        ShardSampler(10, 2, 2)


def test_the_global_batch_rule_and_bad_settings():
    assert Hardware(devices=2, num_nodes=2).per_device_batch(8) == 2
    assert Hardware(devices=2).strategy == "ddp"  # more than one process: data parallel
    with pytest.raises(DedError, match="global batch and must divide over the 3 processes"):
        Hardware(devices=3).per_device_batch(8)
    with pytest.raises(DedError, match="--precision 'fp8'"):
        Hardware(precision="fp8")
    with pytest.raises(DedError, match="--strategy 'horovod'"):
        Hardware(strategy="horovod")


def test_two_processes_follow_one_reduce_their_metrics_write_once_and_resume(tiny_cache, tmp_path):
    one = _train(tiny_cache, tmp_path / "one", "--max-steps", "24")
    two = _train(tiny_cache, tmp_path / "two", "--max-steps", "16", "--devices", "2", "--strategy", "ddp")
    assert two["hardware"]["world_size"] == 2 and two["hardware"]["per_device_batch"] == 2
    assert two["hardware"]["global_batch"] == one["hardware"]["global_batch"] == 4
    assert two["optimiser_steps"] == 16  # optimiser steps, as on one process: the global batch is the same

    # rank 0 alone wrote the run's files: one best.pt, one summary, one log folder, Lightning's two checkpoints
    run = tmp_path / "two"
    assert sorted(p.name for p in (run / "lightning").iterdir()) == ["best.ckpt", "last.ckpt"]
    assert not list(run.rglob("*.tmp")) and len(list(run.rglob("metrics.csv"))) == 1

    # the val metrics in best.pt were reduced over both processes: one process scoring the same val scenes
    # with the same weights finds them again (each scene once; the noise keyed per target)
    model, payload = load_model(run / "best.pt")
    cfg = payload["config"]["train"]
    val = SceneDataset(tiny_cache, "val", stride=cfg["val_stride"], max_scenes=cfg["val_max_scenes"] or None)
    metrics = TrajectoryMetrics()
    with torch.inference_mode():
        for batch in scene_loader(val, batch_size=3):
            mask = batch.target_mask("val")
            scored = model(batch, mask, noise_seed=0).select(mask)
            metrics.update(scored.trajectories, scored.probs, batch.future[mask], scored.sigma, scored.rho)
    assert metrics.compute()["rmse_m"] == pytest.approx(payload["train"]["val_rmse_m"], rel=1e-5)

    # resumed on two processes, from Lightning's last checkpoint, to a longer budget
    resumed = _train(tiny_cache, run, "--max-steps", "24", "--devices", "2", "--strategy", "ddp", "--resume")
    assert resumed["optimiser_steps"] == 24 and (run / "logs" / "resume-1" / "metrics.csv").is_file()

    # the same loss curve within noise: at each validation both runs are within 15 % of each other
    curve_one, curve_two = _val_curve(tmp_path / "one"), _val_curve(run)
    assert len(curve_one) == len(curve_two) == 3
    for a, b in zip(curve_one, curve_two, strict=True):
        assert abs(a - b) <= 0.15 * a, (curve_one, curve_two)


# every model trained by optimiser steps (a fitted one, gbt, has no precision to mix)
GRADIENT_TRAINED = [name for name, a in ARCHITECTURES.items() if a.trained and not a.model.fitted]


@pytest.mark.parametrize("model", GRADIENT_TRAINED)
def test_every_model_trains_in_bf16_mixed_precision_and_predicts_in_32_bit(tiny_cache, tmp_path, model):
    from ded.training.train import plan_run, train

    plan = plan_run(tiny_cache.root, tmp_path / model, model=model,
                    overrides=["train.max_steps=4", "train.val_every_steps=4", "train.max_train_scenes=8",
                               "train.val_max_scenes=4", "train.batch_size=4", "train.threads=1"])
    plan = replace(plan, config=replace(plan.config, model=tiny_config(model)))  # the registry's tiny model
    summary = train(plan, progress=False, hardware=Hardware(accelerator="cpu", precision="bf16-mixed"))
    assert summary["hardware"]["precision"] == "bf16-mixed" and summary["optimiser_steps"] == 4
    assert math.isfinite(summary["best_val_rmse_5s_m"])
    trained, _ = load_model(tmp_path / model / "best.pt")
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "val", stride=10), batch_size=2)))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        prediction = trained.predict(batch, batch.target_mask("val"), noise_seed=0)
    assert prediction.trajectories.dtype == torch.float32 and torch.isfinite(prediction.trajectories).all()


def test_bad_placement_settings_are_one_line_errors(tiny_cache, tmp_path, capsys):
    from ded.cli import main

    assert main(["train", "--data", str(tiny_cache.root), "--out", str(tmp_path / "r"), "--precision", "fp8"]) == 2
    assert "--precision 'fp8': expected one of 32-true, bf16-mixed" in capsys.readouterr().err
    assert main(["train", "--data", str(tiny_cache.root), "--out", str(tmp_path / "r"), "--devices", "3",
                 "--accelerator", "cpu"]) == 2
    assert "must divide over the 3 processes" in capsys.readouterr().err
    assert not (tmp_path / "r" / "run.json").exists()


def test_a_batch_moves_as_lightning_moves_it(tiny_cache):
    """Lightning moves a batch with ``.to(device, non_blocking=True)``; pinned when the loader pins (GPU runs)."""
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "val", stride=10), batch_size=2)))
    moved = batch.to("cpu", non_blocking=True)
    assert torch.equal(moved.history, batch.history) and moved.scene_origin.dtype == torch.float64
    if torch.cuda.is_available():  # pragma: no cover - no GPU here
        assert batch.pin_memory().history.is_pinned()
