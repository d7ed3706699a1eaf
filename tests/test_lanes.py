"""Lanes from the recording's own geometry (ded.data.lanes): lane ids, highD's markings, or the density of
lateral positions; the same lanes and predictions whatever the road's lateral origin or direction of x."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import build

from ded.data.cache import TrajectoryCache, prepare
from ded.data.lanes import LaneModel, from_density, from_lane_ids, from_markings, lane_model_of
from ded.data.readers import read_ngsim
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.deploy.streaming import Predictor
from ded.errors import DedError
from ded.models.baselines.cv import ConstantVelocity
from ded.models.checkpoint import load_model
from ded.models.registry import ARCHITECTURES
from ded.models.shipped import SHIPPED_NAMES, shipped_checkpoint
from ded.units import FEET_TO_METRES, LANE_WIDTH_M


def _tracks_csv(tiny_cache, folder, transform) -> TrajectoryCache:
    """The tiny recording as a tracks csv without lanes (metres), its x turned by ``transform``, prepared."""
    rows = pd.read_csv(tiny_cache.meta["files"][0], sep=r"\s+", header=None, usecols=[0, 1, 4, 5],
                       names=["id", "frame", "x", "y"])
    rows["x"], rows["y"] = transform(rows.x * FEET_TO_METRES), rows.y * FEET_TO_METRES
    folder.mkdir()
    rows.to_csv(folder / "synthetic.csv", index=False, float_format="%.17g")
    prepare([folder / "synthetic.csv"], folder / "cache", layout="tracks", fps=10)
    return TrajectoryCache.open(folder / "cache")


@pytest.fixture(scope="module")
def laid_out(tiny_cache, tmp_path_factory):
    """The same traffic: as written, 50 m further across the road, and mirrored (x -> -x)."""
    root = tmp_path_factory.mktemp("layouts")
    return {"original": _tracks_csv(tiny_cache, root / "original", lambda x: x),
            "shifted": _tracks_csv(tiny_cache, root / "shifted", lambda x: x + 50.0),
            "mirrored": _tracks_csv(tiny_cache, root / "mirrored", lambda x: -x)}


def _row_lanes(cache: TrajectoryCache) -> np.ndarray:
    return cache.lane_models[0].lane_of(np.asarray(cache.arrays["positions"][:, 0], np.float64))


def test_a_shifted_or_mirrored_road_gives_the_same_lanes(laid_out):
    """Lanes from the density of lateral positions: three lanes on the tiny road, whatever its lateral origin;
    a mirrored road has the same lanes numbered from its other side (lane 1 is the leftmost)."""
    original, shifted, mirrored = (laid_out[k].lane_models[0] for k in ("original", "shifted", "mirrored"))
    assert original.source == "density" and original.numbers == (1, 2, 3)
    np.testing.assert_allclose(original.widths_m, LANE_WIDTH_M, atol=0.25)  # the fixture's 12 ft lanes, measured
    np.testing.assert_allclose(np.asarray(shifted.edges_m) - 50.0, original.edges_m, atol=1e-6)
    np.testing.assert_allclose(-np.asarray(mirrored.edges_m)[::-1], original.edges_m, atol=0.11)  # one bin
    lanes = _row_lanes(laid_out["original"])
    assert (_row_lanes(laid_out["shifted"]) == lanes).all()
    assert (4 - _row_lanes(laid_out["mirrored"]) == lanes).mean() > 0.999
    # NGSIM's constant would have split every lane of the shifted road in two
    x = np.asarray(laid_out["shifted"].arrays["positions"][:, 0], np.float64)
    assert (np.floor(x / LANE_WIDTH_M) != np.floor((x - 50.0) / LANE_WIDTH_M)).mean() > 0.5


@pytest.mark.parametrize("name", [*ARCHITECTURES, *SHIPPED_NAMES])
def test_a_shifted_road_gives_the_same_predictions(laid_out, tiny_cache, name):
    """Every model of the registry and both shipped ones: the same agent-relative predictions 50 m across."""
    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=20), batch_size=4))
    model = load_model(shipped_checkpoint(name))[0] if name in SHIPPED_NAMES else build(name, batches)
    outputs = []
    for key in ("original", "shifted"):
        batch = collate_scenes([SceneDataset(laid_out[key], "all", stride=40)[i] for i in (2, 3, 4)])
        outputs.append(model.predict(batch, batch.is_target, noise_seed=1))
    assert outputs[0].trajectories.shape[1] > 5
    torch.testing.assert_close(outputs[1].trajectories, outputs[0].trajectories, atol=1e-3, rtol=0)
    torch.testing.assert_close(outputs[1].probs, outputs[0].probs, atol=1e-3, rtol=0)


def test_a_mirrored_road_mirrors_a_symmetric_models_predictions(laid_out):
    """x -> -x: constant velocity, which treats both sides alike, predicts the mirror image."""
    out = []
    for key in ("original", "mirrored"):
        batch = collate_scenes([SceneDataset(laid_out[key], "all", stride=40)[3]])
        out.append(ConstantVelocity().predict(batch, batch.is_target).trajectories)
    torch.testing.assert_close(out[1] * torch.tensor([-1.0, 1.0]), out[0], atol=1e-4, rtol=0)


def test_lane_ids_markings_and_density():
    rng = np.random.default_rng(0)
    lane = rng.integers(1, 4, 3000)
    x = 10.0 + 3.5 * (lane - 0.5) + rng.normal(0, 0.3, lane.shape)
    model = from_lane_ids(x, lane)
    assert model.source == "lane_ids" and model.numbers == (1, 2, 3)
    np.testing.assert_allclose(model.edges_m, [13.5, 17.0], atol=0.05)
    assert (model.lane_of(x) == lane).mean() > 0.99
    assert from_lane_ids(x, np.full_like(lane, -1)) is None
    density = from_density(x)
    assert density.numbers == (1, 2, 3) and (density.lane_of(x) == lane).mean() > 0.99
    marked = from_markings([0.0, 3.75, 7.5, 11.2])
    assert marked.numbers == (1, 2, 3) and marked.edges_m == (3.75, 7.5)
    np.testing.assert_allclose(marked.widths_m, [3.75, 3.75, 3.7])
    assert lane_model_of(x, np.full_like(lane, -1), [0.0, 3.75, 7.5]).source == "markings"
    assert LaneModel.from_dict(json.loads(json.dumps(model.to_dict()))).lane_of([12.0, 20.0]).tolist() == [1, 3]
    with pytest.raises(DedError, match="increasing"):
        LaneModel((1, 2, 3), (0.0, 1.0, 2.0), (1.0, 1.0, 1.0), (2.0, 1.0), "density")


def test_derived_lanes_agree_with_lane_id_on_the_head_file(head_txt):
    """The lanes estimated from the density of lateral positions alone (Lane_ID ignored) against Lane_ID:
    98.7 % of the rows, ramps (7, 8) included, which a lateral model cannot tell from lane 6."""
    recording = read_ngsim(head_txt)[0]
    x, lane = recording.x_m.astype(np.float32).astype(np.float64), recording.lane_id
    model = from_density(x)
    assert model.numbers == (1, 2, 3, 4, 5, 6)
    agree = model.lane_of(x) == lane
    assert agree.mean() > 0.985
    main = lane <= 5
    assert agree[main].mean() > 0.99


def test_a_cache_carries_its_lane_model_and_an_older_cache_gets_one_on_load(tiny_cache, tmp_path):
    """``prepare`` writes each recording's lane model in meta; a cache written before (no lane_model) measures
    it from its rows when opened, the same model, under the same key."""
    prepare(tiny_cache.meta["files"], tmp_path / "cache")
    written = TrajectoryCache.open(tmp_path / "cache")
    assert written.meta["recordings"][0]["lane_model"]["source"] == "lane_ids"
    meta = json.loads((tmp_path / "cache" / "meta.json").read_text())
    for record in meta["recordings"]:
        del record["lane_model"]
    (tmp_path / "cache" / "meta.json").write_text(json.dumps(meta))
    older = TrajectoryCache.open(tmp_path / "cache")
    assert older.lane_models == written.lane_models and older.meta["key"] == written.meta["key"]


def test_the_predictor_estimates_lanes_from_its_first_minute(laid_out):
    """Without ``lanes`` the Predictor's lane model is the density of its first minute of rows, then fixed."""
    cache = laid_out["shifted"]
    positions = np.asarray(cache.arrays["positions"], np.float64)
    frames = np.repeat(np.asarray(cache.arrays["track_first_frame"]), np.asarray(cache.arrays["track_length"]))
    offsets = np.concatenate([np.arange(n) for n in np.asarray(cache.arrays["track_length"])])
    frames = frames + offsets
    vehicles = np.repeat(np.asarray(cache.arrays["track_vehicle_id"]), np.asarray(cache.arrays["track_length"]))
    predictor = Predictor(ConstantVelocity(), units="m")
    predictor.LANE_ESTIMATE_S = 20.0  # the tiny recording is 32 s long
    for frame in np.unique(frames):
        here = frames == frame
        predictor.update(int(frame), np.column_stack([vehicles[here], positions[here]]))
    estimated = predictor.lane_model
    assert estimated.numbers == cache.lane_models[0].numbers
    np.testing.assert_allclose(estimated.edges_m, cache.lane_models[0].edges_m, atol=0.5)
    first_minute = frames < frames.min() + 200
    assert estimated == from_density(positions[first_minute, 0].astype(np.float32).astype(np.float64))
    with pytest.raises(DedError, match="LaneModel"):
        Predictor(ConstantVelocity(), lanes={"edges": [1.0]})


def test_a_highd_recording_without_lane_ids_takes_its_lanes_from_the_markings(tiny_cache, tmp_path):
    """highD's lane lines, turned into the recording's frame, are the lane model where laneId is absent: a row
    away from a lane change gets the lane between the source road's 12 ft lines it drives between."""
    from ded.cli import main

    assert main(["convert", tiny_cache.meta["files"][0], "--to", "highd", "--out", str(tmp_path / "hd")]) == 0
    tracks = pd.read_csv(tmp_path / "hd" / "01_tracks.csv")
    tracks.drop(columns=["laneId"]).to_csv(tmp_path / "hd" / "01_tracks.csv", index=False)
    prepare([tmp_path / "hd"], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    model = cache.lane_models[0]
    assert model.source == "markings" and (np.asarray(cache.arrays["lane_id"]) == -1).all()
    derived = model.lane_of(np.asarray(cache.arrays["positions"][:, 0], np.float64))
    source = np.asarray(tiny_cache.arrays["lane_id"])
    assert len(derived) == len(source)
    x_source = np.asarray(tiny_cache.arrays["positions"][:, 0], np.float64)
    centred = np.abs(x_source - (np.floor(x_source / LANE_WIDTH_M) + 0.5) * LANE_WIDTH_M) < 1.0  # not mid-change
    assert (derived[centred] == np.floor(x_source[centred] / LANE_WIDTH_M) + 1).mean() > 0.99
