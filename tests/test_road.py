"""The road context of the data layer: every number against a slow pairwise reference, padding, mirroring."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from random_scenes import derived_lane, random_scene

from ded.data.batch import SceneItem
from ded.data.road import (
    CONTEXT_EDGES_M,
    CONTEXT_LANES,
    DENSITY_SCALE_PER_KM,
    GAP_SCALE_M,
    ROAD_CONTEXT_DIM,
    ROAD_CONTEXT_NAMES,
    SELF_BIN,
    SPEED_SCALE_M_S,
    road_context,
)
from ded.data.scenes import collate_scenes
from ded.units import FUTURE_POINTS, LANE_WIDTH_M, STEP_DT_S


def reference_context(scene, origin_x: float, position: np.ndarray) -> np.ndarray:
    """The context of every agent, one pair at a time in plain Python (the module docstring's table)."""
    n = scene.num_agents
    h, valid = scene.history.astype(np.float64), scene.history_valid
    speeds = [(h[i, 15, 1] - h[i, 14, 1]) / STEP_DT_S if valid[i, 15] and valid[i, 14] else math.nan for i in range(n)]
    lanes = [float(scene.lane_id[i]) if scene.lane_id[i] >= 0
             else derived_lane(scene, position[i, 0] + origin_x) for i in range(n)]
    bins = [(CONTEXT_EDGES_M[k], CONTEXT_EDGES_M[k + 1]) for k in range(len(CONTEXT_EDGES_M) - 1) if k != SELF_BIN]
    rows = []
    for i in range(n):
        own = 0.0 if math.isnan(speeds[i]) else speeds[i]
        speed_block, density_block, empty_block = [], [], []
        for d in CONTEXT_LANES:
            for low, high in bins:
                inside = [j for j in range(n) if j != i and lanes[j] == lanes[i] + d
                          and low < position[j, 1] - position[i, 1] <= high]
                known = [speeds[j] for j in inside if not math.isnan(speeds[j])]
                speed_block.append((sum(known) / len(known) - own) / SPEED_SCALE_M_S if known else 0.0)
                density_block.append(len(inside) / ((high - low) / 1000.0) / DENSITY_SCALE_PER_KM)
                empty_block.append(0.0 if inside else 1.0)
        same = [(position[j, 1] - position[i, 1], j) for j in range(n) if j != i and lanes[j] == lanes[i]]
        neighbours = []
        for chosen in (min([(dy, j) for dy, j in same if dy > 0], default=None),
                       min([(-dy, j) for dy, j in same if dy < 0], default=None)):
            if chosen is None:
                neighbours += [0.0, 0.0, 1.0]
            else:
                gap, j = chosen
                difference = 0.0 if math.isnan(speeds[j]) else (speeds[j] - own) / SPEED_SCALE_M_S
                neighbours += [gap / GAP_SCALE_M, difference, 0.0]
        rows.append(speed_block + density_block + empty_block + neighbours)
    return np.asarray(rows)


def test_context_matches_a_slow_pairwise_reference():
    scenes = [random_scene(60, seed=3), random_scene(25, seed=4)]  # the second is padded
    batch = collate_scenes(scenes)
    context = road_context(batch).double().numpy()
    assert context.shape == (2, 60, ROAD_CONTEXT_DIM) and len(set(ROAD_CONTEXT_NAMES)) == ROAD_CONTEXT_DIM
    for b, scene in enumerate(scenes):
        n = scene.num_agents
        want = reference_context(scene, float(batch.scene_origin[b, 0]), batch.position[b, :n].double().numpy())
        np.testing.assert_allclose(context[b, :n], want, rtol=1e-4, atol=1e-4)
        assert (context[b, n:] == 0).all()  # padding
    assert np.isfinite(context).all()
    far = ROAD_CONTEXT_NAMES.index("lane_ahead_150_250_m_empty")
    assert (context[0, :, far] == 0).sum() > 10  # the far bins are filled on a 600 m road of 60 agents


def _straight_scene(y0: list[float], lanes: list[int], speeds: list[float]):
    """Agents driving straight along their lanes at constant speeds (m/s), positions at the anchor y0 (m)."""
    n = len(y0)
    t = np.arange(-15, 1) * STEP_DT_S
    y = np.asarray(y0)[:, None] + np.asarray(speeds)[:, None] * t
    x = ((np.asarray(lanes) - 0.5) * LANE_WIDTH_M)[:, None] + 0 * t
    points = np.stack([x, y], axis=-1)
    anchor = points[:, -1]
    return SceneItem(
        history=(points - anchor[:, None]).astype(np.float32), history_valid=np.ones((n, 16), bool),
        future=np.zeros((n, FUTURE_POINTS, 2), np.float32), future_valid=np.zeros((n, FUTURE_POINTS), bool),
        anchor_position=anchor, is_target=np.ones(n, bool), partition=np.zeros(n, np.int64),
        lane_id=np.asarray(lanes, np.int64), vehicle_id=np.arange(n, dtype=np.int64),
        track=np.arange(n, dtype=np.int64), recording=np.int64(0), frame=np.int64(100),
    )


def test_a_queue_ahead_reads_in_the_far_bin_of_the_own_lane():
    # agent 0 at 30 m/s in lane 2; a queue of five at 5 m/s 180-240 m ahead in lane 2; one car beside in lane 3
    scene = _straight_scene([0, 180, 195, 210, 225, 240, 10], [2, 2, 2, 2, 2, 2, 3], [30, 5, 5, 5, 5, 5, 28])
    context = road_context(collate_scenes([scene]))[0, 0].double()
    value = {name: float(context[k]) for k, name in enumerate(ROAD_CONTEXT_NAMES)}
    assert value["lane_ahead_150_250_m_speed"] == pytest.approx((5 - 30) / SPEED_SCALE_M_S, abs=1e-4)
    assert value["lane_ahead_150_250_m_density"] == pytest.approx(5 / 0.1 / DENSITY_SCALE_PER_KM)
    assert value["lane_ahead_150_250_m_empty"] == 0 and value["lane_ahead_0_25_m_empty"] == 1
    assert value["lane_plus_1_ahead_0_25_m_speed"] == pytest.approx((28 - 30) / SPEED_SCALE_M_S, abs=1e-4)
    assert value["lane_minus_1_ahead_0_25_m_empty"] == 1  # nobody in lane 1
    assert value["leader_gap"] == pytest.approx(180 / GAP_SCALE_M, abs=1e-5) and value["no_follower"] == 1


def test_mirroring_the_scene_swaps_the_left_and_right_lanes():
    """The training augmentation's mirror (x -> -x, lanes renumbered) swaps lane - 1 and lane + 1."""
    from ded.training.module import mirror_lateral

    rng = np.random.default_rng(6)
    n = 40
    scene = _straight_scene(list(rng.uniform(0, 400, n)), list(rng.integers(1, 6, n)), list(rng.uniform(3, 30, n)))
    batch = collate_scenes([scene])
    context, mirrored = road_context(batch), road_context(mirror_lateral(batch))
    names = ROAD_CONTEXT_NAMES
    for k, name in enumerate(names):
        twin = name.replace("lane_minus_1_", "LEFT").replace("lane_plus_1_", "lane_minus_1_").replace(
            "LEFT", "lane_plus_1_")
        torch.testing.assert_close(mirrored[..., k], context[..., names.index(twin)], atol=1e-5, rtol=1e-5)


def test_the_ahead_models_see_traffic_beyond_their_window():
    """Traffic 200 m ahead in the own lane moves ded-ahead's and cslstm-ahead's prediction of an agent; the
    faithful models, whose neighbours are within +-30 m, do not see it."""
    from dataclasses import replace

    from ded.models.registry import architecture, tiny_config

    near = _straight_scene([0, 12], [2, 2], [25, 24])
    far = _straight_scene([0, 12, 200, 210, 220], [2, 2, 2, 2, 2], [25, 24, 3, 3, 3])
    for name, faithful in (("ded-ahead", "ded"), ("cslstm-ahead", "cslstm")):
        outputs = {}
        for model_name in (name, faithful):
            arch = architecture(model_name)
            torch.manual_seed(0)
            model = arch.model(replace(tiny_config(name), road_context=model_name == name)).eval()
            for parameter in model.parameters():  # weights at random, not the zero-initialised output
                torch.nn.init.normal_(parameter, std=0.2)
            rows = []
            for scene in (near, far):
                batch = collate_scenes([scene])
                torch.manual_seed(1)
                with torch.no_grad():
                    rows.append(model.predict(batch, noise_seed=0).trajectories[0, 0])
            outputs[model_name] = rows
        assert not torch.allclose(*outputs[name]), name
        torch.testing.assert_close(*outputs[faithful])


def test_mirroring_keeps_derived_lanes_with_the_known_ones():
    """A scene where some agents have no Lane_ID: after the mirror, the lanes derived from positions are
    the known lanes' reflection too, so agents of one lane stay in one lane (the road context reads them)."""
    from ded.data.road import agent_lanes
    from ded.training.module import mirror_lateral

    rng = np.random.default_rng(7)
    n = 30
    lanes = rng.integers(2, 6, n)  # lanes 2..5 of a 5-lane road
    scene = _straight_scene(list(rng.uniform(0, 300, n)), list(lanes), list(rng.uniform(5, 30, n)))
    scene.lane_id = np.where(rng.random(n) < 0.5, -1, scene.lane_id)  # half without a Lane_ID
    batch = collate_scenes([scene])
    known = batch.lane_id[0] >= 0
    assert known.any() and (~known).any()
    before, after = agent_lanes(batch)[0], agent_lanes(mirror_lateral(batch))[0]
    low, high = int(batch.lane_id[0][known].min()), int(batch.lane_id[0][known].max())
    torch.testing.assert_close(after, low + high - before)  # known and derived alike
    torch.testing.assert_close(mirror_lateral(mirror_lateral(batch)).scene_origin, batch.scene_origin)


def test_the_last_second_is_the_scene_one_second_earlier():
    """``last_second=True`` appends the context of the scene as it was at f - 1 s: for agents at constant
    speeds, exactly the context of the same scene with every agent 1 s back along its lane; an agent
    that was not there yet gets zeros in that half."""
    from ded.data.road import LAST_SECOND_S, road_context_dim

    rng = np.random.default_rng(11)
    n = 30
    y0, lanes, speeds = rng.uniform(0, 400, n), rng.integers(1, 6, n), rng.uniform(3, 30, n)
    batch = collate_scenes([_straight_scene(list(y0), list(lanes), list(speeds))])
    both = road_context(batch, last_second=True)
    assert both.shape[-1] == road_context_dim(True) == 2 * ROAD_CONTEXT_DIM
    torch.testing.assert_close(both[..., :ROAD_CONTEXT_DIM], road_context(batch))
    earlier = collate_scenes([_straight_scene(list(y0 - speeds * LAST_SECOND_S), list(lanes), list(speeds))])
    torch.testing.assert_close(both[..., ROAD_CONTEXT_DIM:], road_context(earlier), atol=1e-4, rtol=1e-4)
    # agent 0 entered 0.4 s ago: no point at f - 1 s, so zeros there, and nobody's neighbour then
    batch.history_valid[0, 0, :13] = False
    late = road_context(batch, last_second=True)
    assert torch.all(late[0, 0, ROAD_CONTEXT_DIM:] == 0) and torch.any(late[0, 0, :ROAD_CONTEXT_DIM] != 0)


def test_the_last_second_switch_widens_the_models_context_and_needs_the_context():
    from dataclasses import replace

    from ded.models.registry import architecture, tiny_config

    scene = _straight_scene([0, 12, 200, 210], [2, 2, 2, 2], [25, 24, 3, 3])
    batch = collate_scenes([scene])
    for name in ("ded-ahead", "cslstm-ahead"):
        arch = architecture(name)
        model = arch.model(replace(tiny_config(name), road_context_last_second=True)).eval()
        with torch.no_grad():
            assert torch.isfinite(model.predict(batch, noise_seed=0).trajectories).all()
        with pytest.raises(ValueError, match="road_context_last_second needs"):
            replace(tiny_config(name), road_context=False, road_context_last_second=True)
