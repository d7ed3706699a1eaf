"""`ded plot`: every figure through the real command line, readable files, clear errors; the lanes from the data."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import build
from PIL import Image

from ded.cli import main
from ded.config import to_dict
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.models.checkpoint import save_checkpoint
from ded.training.config import RunConfig
from ded.units import FEET_TO_METRES
from ded.viz.calibration import plot_calibration
from ded.viz.common import find_scene, lanes_of


def run(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def ded_checkpoint(tiny_cache, tmp_path_factory):
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = build("ded:full", batches)
    path = tmp_path_factory.mktemp("ckpt") / "ded.pt"
    save_checkpoint(path, model.name, model, to_dict(RunConfig(model=model.config)), {"train": {}})
    return path


def image_size(path):
    with Image.open(path) as image:
        return image.size


def test_lanes_come_from_the_data(tiny_cache):
    """The synthetic highway's three lanes (centres 6, 18, 30 ft), edges halfway between them."""
    batch = find_scene(tiny_cache, None, None)
    lanes = lanes_of(tiny_cache, batch.track[0][batch.agent_valid[0]].numpy())
    assert [lane.lane_id for lane in lanes] == [1, 2, 3]
    centres = np.array([lane.centre_x for lane in lanes])
    assert centres == pytest.approx(np.array([6.0, 18.0, 30.0]) * FEET_TO_METRES, abs=0.3)
    assert lanes[0].right_x == pytest.approx(lanes[1].left_x)
    assert lanes[1].right_x == pytest.approx((centres[1] + centres[2]) / 2)


@pytest.mark.parametrize("suffix", [".png", ".pdf"])
def test_scene_figure(tiny_cache, tmp_path, capsys, suffix):
    out = tmp_path / f"scene{suffix}"
    code, printed, _ = run(["plot", "scene", "--data", str(tiny_cache.root), "--model", "cv-kalman",
                            "--out", str(out)], capsys)
    assert code == 0 and out.is_file() and str(out) in printed
    if suffix == ".png":
        width, height = image_size(out)
        assert width > 1000 and height > 200
    else:
        assert out.read_bytes().startswith(b"%PDF")


def test_scene_zoom_on_a_vehicle_and_its_errors(tiny_cache, ded_checkpoint, tmp_path, capsys):
    batch = find_scene(tiny_cache, None, None)
    vehicle, frame = int(batch.vehicle_id[0, 0]), int(batch.frame[0])
    out = tmp_path / "zoom.png"
    code, _, err = run(["plot", "scene", "--data", str(tiny_cache.root), "--checkpoint", str(ded_checkpoint),
                        "--frame", str(frame), "--vehicle", str(vehicle), "--out", str(out)], capsys)
    assert code == 0, err
    assert image_size(out)[0] > 1000
    code, _, err = run(["plot", "scene", "--data", str(tiny_cache.root), "--model", "cv", "--frame", str(frame),
                        "--vehicle", "999", "--out", str(tmp_path / "x.png")], capsys)
    assert code == 2 and f"vehicle 999 is not on the road at frame {frame}" in err
    code, _, err = run(["plot", "scene", "--data", str(tiny_cache.root), "--model", "cv", "--frame", "100000",
                        "--out", str(tmp_path / "x.png")], capsys)
    assert code == 2 and "no anchor at frame 100000" in err and "anchors run from frame" in err
    code, _, err = run(["plot", "scene", "--data", str(tiny_cache.root), "--model", "cv",
                        "--out", str(tmp_path / "x.svg")], capsys)
    assert code == 2 and "--out must end in .png or .pdf" in err
    assert not (tmp_path / "x.png").exists()


def test_calibration_figure(tiny_cache, ded_checkpoint, tmp_path, capsys):
    out = tmp_path / "calibration.png"
    code, printed, err = run(["plot", "calibration", "--data", str(tiny_cache.root), "--checkpoint",
                              str(ded_checkpoint), "--split", "val", "--out", str(out)], capsys)
    assert code == 0, err
    assert image_size(out)[0] > 1000
    with pytest.raises(DedError, match="needs a full DED checkpoint"):
        from ded.evaluation.untrained import build_untrained

        plot_calibration(build_untrained("cv", tiny_cache), tiny_cache, tmp_path / "c.png")


def test_curves_figure_from_a_runs_logs(tmp_path, capsys):
    run_dir = tmp_path / "run"
    (run_dir / "logs").mkdir(parents=True)
    steps = np.arange(9, 600, 10)
    train = pd.DataFrame({"epoch": 0, "step": steps, "train_loss": 5.0 * np.exp(-steps / 200) + 1.0})
    val = pd.DataFrame({"epoch": 0, "step": [99, 199, 299, 399, 499, 599], "val_nll": [3.5, 3.2, 3.0, 2.9, 2.9, 2.8],
                        "val_rmse_5s": [7.9, 7.6, 7.4, 7.3, 7.35, 7.32]})
    pd.concat([train, val]).to_csv(run_dir / "logs" / "metrics.csv", index=False)
    (run_dir / "train-summary.json").write_text(json.dumps(
        {"architecture": "ded", "best_val_rmse_5s_m": 7.3, "cv_kalman_val_nll": 3.7,
         "cv_val_rmse_m": [0.9, 2.1, 3.7, 5.7, 7.9]}))
    out = tmp_path / "curves.png"
    code, _, err = run(["plot", "curves", str(run_dir), "--out", str(out)], capsys)
    assert code == 0, err
    assert image_size(out)[0] > 1000
    code, _, err = run(["plot", "curves", str(tmp_path / "empty"), "--out", str(out)], capsys)
    assert code == 2 and "no training logs" in err


def test_horizon_figure_from_evaluate_and_bench_results(tiny_cache, tmp_path, capsys):
    for model in ("cv", "cv-kalman"):
        assert main(["evaluate", "--data", str(tiny_cache.root), "--model", model, "--split", "val",
                     "--json", str(tmp_path / f"{model}.json"), "--bootstrap", "20"]) == 0
    # a bench entry wraps the result in a record with its label
    result = json.loads((tmp_path / "cv-kalman.json").read_text())
    (tmp_path / "entry.json").write_text(json.dumps({"label": "CV-Kalman (bench)", "result": result}))
    capsys.readouterr()
    out = tmp_path / "horizon.png"
    code, _, err = run(["plot", "horizon", str(tmp_path / "cv.json"), str(tmp_path / "cv-kalman.json"),
                        str(tmp_path / "entry.json"), "--out", str(out)], capsys)
    assert code == 0, err
    assert image_size(out)[0] > 1000
    (tmp_path / "bad.json").write_text(json.dumps({"rmse_m": [1, 2]}))
    code, _, err = run(["plot", "horizon", str(tmp_path / "bad.json"), "--out", str(out)], capsys)
    assert code == 2 and "bad.json: field rmse_m is missing or not 5 values" in err
    code, _, err = run(["plot", "horizon", str(tmp_path / "cv.json"), "--label", "a", "--label", "b",
                        "--out", str(out)], capsys)
    assert code == 2 and "--label was given 2 times for 1 results" in err


def test_replay_animation(tiny_cache, ded_checkpoint, tmp_path, capsys):
    batch = find_scene(tiny_cache, None, None)
    out = tmp_path / "replay.gif"
    code, printed, err = run(["plot", "replay", "--data", str(tiny_cache.root), "--checkpoint", str(ded_checkpoint),
                              "--start", str(int(batch.frame[0])), "--seconds", "1", "--every", "5",
                              "--vehicle", str(int(batch.vehicle_id[0, 0])), "--out", str(out)], capsys)
    assert code == 0, err
    with Image.open(out) as image:
        assert image.n_frames == 3  # frames start, start + 5, start + 10
    assert "prediction per frame median" in printed
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary left
