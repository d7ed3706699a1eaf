"""The leader the scene's trees and benchmarks/leader_future_probe.py read is the nearest agent ahead in
the lane (a pairwise reference), and the probe's short form writes every row."""

from __future__ import annotations

import json
import math

import numpy as np
from helpers import benchmark_module

from ded.data.road import agent_lanes
from ded.data.scenes import SceneDataset, scene_loader
from ded.models.baselines.gbt_features import scene_features_and_leaders

probe = benchmark_module("leader_future_probe")


def test_the_leader_is_the_nearest_agent_ahead_in_the_lane(tiny_cache):
    checked = 0
    for batch in scene_loader(SceneDataset(tiny_cache, "train", stride=5), batch_size=4):
        lane = agent_lanes(batch)
        lead = scene_features_and_leaders(batch)[1]
        y = batch.position[..., 1]
        for s in range(lead.shape[0]):
            for i in range(lead.shape[1]):
                if not batch.agent_valid[s, i]:
                    assert lead[s, i] == -1
                    continue
                ahead = [j for j in range(lead.shape[1]) if j != i and batch.agent_valid[s, j]
                         and lane[s, j] == lane[s, i] and y[s, j] > y[s, i]]
                expected = min(ahead, key=lambda j: float(y[s, j])) if ahead else -1
                found = int(lead[s, i])
                assert found == expected or (found >= 0 and math.isclose(float(y[s, found]), float(y[s, expected])))
                checked += expected >= 0
    assert checked > 20


def test_short_form_writes_every_row(tiny_cache, tmp_path):
    out = tmp_path / "probe.json"
    assert probe.main(["--data", str(tiny_cache.root), "--out", str(out), "--train-stride", "5",
                       "--val-stride", "5", "--rounds", "1"]) == 0
    report = json.loads(out.read_text())
    assert report["val_targets"] > 0 and 0 < report["leader_share_val"] <= 1
    labels = set(report["rows"])
    assert {"trees", "trees, + leader, recorded", "+ smoothed kinematics + the leader's features"} <= labels
    assert any("predicted (round 1)" in label for label in labels)
    assert all(np.isfinite(value) and value > 0 for value in report["rows"].values())
    assert report["cv_rmse_5s_m"] > 0 and "command" in report
