"""Samples, splits and the cache (PROTOCOL sections 2 and 3), with the reference figures of section 4."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import straight_vehicle
from ded.data.cache import TrajectoryCache, prepare
from ded.data.readers import read_ngsim
from ded.data.scenes import SceneDataset, scene_loader
from ded.data.splits import cslstm_cut_off, split_vehicles
from ded.errors import DedError, InputFileError
from ded.evaluation.evaluate import evaluate
from ded.models.baselines.cv import ConstantVelocity
from ded.units import FEET_TO_METRES


@pytest.fixture(scope="module")
def head_cache(tmp_path_factory, head_txt):
    out = tmp_path_factory.mktemp("caches") / "head"
    prepare([head_txt], out)
    return TrajectoryCache.open(out)


@pytest.fixture(scope="module")
def partial_cache(tmp_path_factory, partial_csv):
    out = tmp_path_factory.mktemp("caches") / "partial"
    prepare([partial_csv], out)
    return TrajectoryCache.open(out)


def test_reference_figures_head_txt_all(head_cache):
    """PROTOCOL section 4: 53,615 targets, CV RMSE 0.73 / 1.79 / 3.12 / 4.77 / 6.73 m."""
    result = evaluate(ConstantVelocity(), head_cache, partition="all", n_boot=50)
    assert result["n_targets"] == 53_615
    assert result["rmse_m"] == pytest.approx([0.73, 1.79, 3.12, 4.77, 6.73], abs=0.01)


def test_reference_figures_partial_csv_test(partial_cache):
    """PROTOCOL section 4: 28,994 test targets, CV RMSE 0.73 / 1.88 / 3.44 / 5.37 / 7.66 m."""
    result = evaluate(ConstantVelocity(), partial_cache, partition="test", n_boot=50)
    assert result["n_targets"] == 28_994
    assert result["n_vehicles"] == 41
    assert result["rmse_m"] == pytest.approx([0.73, 1.88, 3.44, 5.37, 7.66], abs=0.01)
    lo, hi = np.array(result["rmse_ci95_m"]).T
    assert (lo < np.array(result["rmse_m"])).all() and (np.array(result["rmse_m"]) < hi).all()


def test_paper_split_counts(head_cache, partial_cache):
    """The data README: 104 / 30 / 15 vehicles for the .txt, 290 / 83 / 41 for the .csv."""
    for cache, expected in ((head_cache, (104, 30, 15)), (partial_cache, (290, 83, 41))):
        parts = cache.meta["counts"]["partitions"]
        assert (parts["train"]["vehicles"], parts["val"]["vehicles"], parts["test"]["vehicles"]) == expected
        assert sum(parts[p]["targets"] for p in ("train", "val", "test")) == parts["all"]["targets"]
    assert partial_cache.meta["counts"]["partitions"]["all"]["targets"] == 177_461


def test_split_rules_by_vehicle():
    ids = np.array([5, 1, 2, 3, 4, 6, 7, 8, 9, 10, 10, 10])
    paper = split_vehicles(ids, "paper")  # 10 vehicles: 7 train, 2 val, 1 test, by sorted id
    assert dict(zip(ids.tolist(), paper.tolist(), strict=True)) == {
        1: 0, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 7: 0, 8: 1, 9: 1, 10: 2}
    cslstm = split_vehicles(np.array([1, 70, 71, 80, 81, 100]), "cslstm")
    assert cslstm.tolist() == [0, 0, 1, 1, 2, 2]
    with pytest.raises(ValueError, match="unknown split rule"):
        split_vehicles(ids, "random")


def test_cslstm_cut_offs_are_computed_in_single_precision():
    """CS-LSTM's preprocess_data.m holds traj as single: round(0.7 * max id) is a single product, rounded
    half away from zero. For a largest id of 45 that is 0.7f * 45 = 31.5 -> 32, where double gives 31."""
    assert np.float32(0.7) * np.float32(45) == np.float32(31.5) and 0.7 * 45 < 31.5
    assert cslstm_cut_off(45, 0.7) == 32 and cslstm_cut_off(45, 0.8) == 36
    assert cslstm_cut_off(15, 0.7) == 11  # 10.5: half away from zero (np.round would give 10)
    ids = np.arange(1, 200_001)
    double = {share: np.floor(share * ids.astype(np.float64) + 0.5) for share in (0.7, 0.8)}  # the old rule
    differs = ids[cslstm_cut_off(ids, 0.7) != double[0.7]]
    assert len(differs) == 4_681  # of the ids up to 200,000, all ending in 5, single one higher
    assert (differs % 10 == 5).all() and (cslstm_cut_off(differs, 0.7) - double[0.7][differs - 1] == 1).all()
    assert differs[:3].tolist() == [45, 85, 165]
    assert (cslstm_cut_off(ids, 0.8) == double[0.8]).all()  # 0.8 * id never comes near a half
    for share in (0.7, 0.8):  # multiplying in double, then rounding to single, gives the same cut-offs
        in_double = (share * ids.astype(np.float64)).astype(np.float32).astype(np.float64)
        assert (cslstm_cut_off(ids, share) == np.floor(in_double + 0.5)).all()


def test_cslstm_split_where_single_and_double_disagree(tmp_path, write_txt):
    # largest 45: train <= 32 (double would say 31, sending vehicle 32 to val), val <= 36, test above
    ids = np.array([1, 31, 32, 33, 36, 37, 45])
    assert split_vehicles(ids, "cslstm").tolist() == [0, 0, 0, 1, 1, 2, 2]
    ids = np.array([59, 60, 61, 68, 69, 85])  # largest 85: train <= 60 (double: 59), val <= 68
    assert split_vehicles(ids, "cslstm").tolist() == [0, 0, 1, 1, 2, 2]
    lines = [row for v in (1, 32, 33, 45) for row in straight_vehicle(v, 0, 5, 40.0, y0_ft=50.0 * v)]
    meta = prepare([write_txt(lines)], tmp_path / "c", split_rule="cslstm")
    parts = meta["counts"]["partitions"]
    assert [parts[p]["vehicles"] for p in ("train", "val", "test")] == [2, 1, 1]  # 1 and 32 / 33 / 45


def test_cslstm_rule_is_recorded(tmp_path, head_txt):
    meta = prepare([head_txt], tmp_path / "c", split_rule="cslstm")
    assert meta["split_rule"] == "cslstm"
    assert TrajectoryCache.open(tmp_path / "c").meta["split_rule"] == "cslstm"


def test_history_and_future_match_the_raw_file(head_cache, head_txt):
    (recording,) = read_ngsim(head_txt)
    dataset = SceneDataset(head_cache, partition="all", stride=1)
    scene = dataset[400]
    frame = int(scene.frame)
    agent = int(np.flatnonzero(scene.is_target)[0])
    vehicle = scene.vehicle_id[agent]
    rows = recording.vehicle_id == vehicle
    lookup = dict(zip(recording.frame[rows].tolist(), np.stack([recording.x_m[rows], recording.y_m[rows]], 1),
                      strict=True))
    anchor = lookup[frame]
    expected_history = np.array([lookup[frame + o] - anchor for o in range(-30, 1, 2)])
    expected_future = np.array([lookup[frame + o] - anchor for o in range(2, 51, 2)])
    np.testing.assert_allclose(scene.history[agent], expected_history, atol=1e-4)
    np.testing.assert_allclose(scene.future[agent], expected_future, atol=1e-4)
    np.testing.assert_allclose(scene.anchor_position[agent], anchor, atol=1e-4)


def _tiny_recording(write_txt):
    # vehicle 1: frames 0..199 (long enough to be a target); vehicle 2 enters at 100 (short history
    # at early anchors); vehicle 3 has a frame gap at 150 (two segments)
    lines = straight_vehicle(1, 0, 200, 40.0, x_ft=6.0)
    lines += straight_vehicle(2, 100, 100, 40.0, x_ft=18.0, y0_ft=200.0)
    lines += [row for row in straight_vehicle(3, 0, 200, 40.0, x_ft=30.0, y0_ft=-50.0) if int(row.split()[1]) != 150]
    return write_txt(lines)


def test_targets_neighbours_and_segments(tmp_path, write_txt):
    meta = prepare([_tiny_recording(write_txt)], tmp_path / "c")
    counts = meta["counts"]
    assert counts["vehicles"] == 3 and counts["segments"] == 4 and counts["segment_splits"] == 1
    # targets: a track of L frames has L - 80 anchors with the full 16 + 25 points
    assert counts["partitions"]["all"]["targets"] == 120 + 20 + 70 + 0
    cache = TrajectoryCache.open(tmp_path / "c")
    dataset = SceneDataset(cache, partition="all")
    anchors = dict(zip(dataset.anchor_frame.tolist(), range(len(dataset)), strict=True))
    scene = dataset[anchors[110]]  # vehicle 2 is present with 11 frames of history: a neighbour
    by_vehicle = dict(zip(scene.vehicle_id.tolist(), range(len(scene.track)), strict=True))
    assert scene.is_target[by_vehicle[1]] and not scene.is_target[by_vehicle[2]]
    assert scene.history_valid[by_vehicle[2]].tolist() == [False] * 10 + [True] * 6
    assert not scene.history[by_vehicle[2]][:10].any()  # masked points are zero, not garbage
    # vehicle 3's second segment starts at 151: at anchor 160 (no target there) it has 5 history points
    with_history = SceneDataset(cache, partition="all", require_future=False)
    assert with_history.anchor_frame.max() == 199 and dataset.anchor_frame.max() == 149
    scene = with_history[int(np.flatnonzero(with_history.anchor_frame == 160)[0])]
    by_vehicle = dict(zip(scene.vehicle_id.tolist(), range(len(scene.track)), strict=True))
    assert scene.history_valid[by_vehicle[3]].sum() == 5
    assert not scene.is_target[by_vehicle[3]]


def test_stride_and_batch(tmp_path, write_txt):
    prepare([_tiny_recording(write_txt)], tmp_path / "c")
    cache = TrajectoryCache.open(tmp_path / "c")
    full, strided = SceneDataset(cache, "all", stride=1), SceneDataset(cache, "all", stride=5)
    assert (strided.anchor_frame % 5 == 0).all()
    assert set(strided.anchor_frame) == {f for f in full.anchor_frame if f % 5 == 0}
    batch = next(iter(scene_loader(full, batch_size=4)))
    assert batch.history.shape[:2] == batch.agent_valid.shape and batch.history.shape[2:] == (16, 2)
    assert batch.future.shape[2:] == (25, 2)
    # positions are relative to the scene's mean; recover the absolute position of vehicle 1
    b, n = 0, int((batch.vehicle_id[0] == 1).nonzero()[0, 0])
    absolute = batch.scene_origin[b] + batch.position[b, n].double()
    assert absolute[0].item() == pytest.approx(6.0 * FEET_TO_METRES, abs=1e-4)
    assert not batch.target_mask("test")[~batch.agent_valid].any()
    assert torch_all_equal(batch.target_mask("all"), batch.is_target)


def torch_all_equal(a, b) -> bool:
    return bool((a == b).all())


def test_neighbour_window(tmp_path, write_txt):
    prepare([_tiny_recording(write_txt)], tmp_path / "c")
    cache = TrajectoryCache.open(tmp_path / "c")
    batch = next(iter(scene_loader(SceneDataset(cache, "all"), batch_size=1)))
    window = batch.neighbour_mask(longitudinal_m=30.0, lateral_m=8.0)
    lateral = (batch.position[0, :, None, 0] - batch.position[0, None, :, 0]).abs()
    longitudinal = (batch.position[0, :, None, 1] - batch.position[0, None, :, 1]).abs()
    expected = (lateral <= 8.0) & (longitudinal <= 30.0)
    expected.fill_diagonal_(False)
    assert torch_all_equal(window[0], expected)
    full = batch.neighbour_mask(float("inf"), float("inf"))
    assert full[0].sum() == batch.agent_valid[0].sum() * (batch.agent_valid[0].sum() - 1)


def test_cache_is_reused_and_rebuilt(tmp_path, write_txt):
    source = _tiny_recording(write_txt)
    first = prepare([source], tmp_path / "c")
    assert first["reused"] is False
    assert prepare([source], tmp_path / "c")["reused"] is True
    assert prepare([source], tmp_path / "c", split_rule="cslstm")["reused"] is False  # key changed
    source.write_text(source.read_text() + " ".join(straight_vehicle(9, 0, 1, 40.0)) + "\n")
    assert prepare([source], tmp_path / "c", split_rule="cslstm")["reused"] is False  # file changed
    meta = json.loads((tmp_path / "c" / "meta.json").read_text())
    assert meta["counts"]["vehicles"] == 4


def test_failed_prepare_leaves_no_cache(tmp_path, write_txt):
    good = _tiny_recording(write_txt)
    bad = write_txt(straight_vehicle(1, 0, 3, 40.0) + ["1 2 3 garbage"], name="bad.txt")
    with pytest.raises(InputFileError):
        prepare([good, bad], tmp_path / "c")
    assert not (tmp_path / "c").exists()
    assert not any(p.name.startswith(".c.") for p in tmp_path.iterdir())  # no temporary left


def test_open_rejects_what_is_not_a_cache(tmp_path):
    with pytest.raises(DedError, match="not a ded cache"):
        TrajectoryCache.open(tmp_path)
    (tmp_path / "meta.json").write_text('{"format_version": 1}')
    with pytest.raises(DedError, match="field key is missing"):
        TrajectoryCache.open(tmp_path)


def test_prepare_never_deletes_a_folder_that_is_not_a_cache(tmp_path, write_txt):
    source = _tiny_recording(write_txt)
    precious = tmp_path / "precious.txt"
    precious.write_text("keep me")
    with pytest.raises(DedError, match="not a ded cache"):
        prepare([source], tmp_path)
    assert precious.read_text() == "keep me" and source.is_file()
    with pytest.raises(DedError, match="not a folder"):
        prepare([source], precious)


def test_test_evaluation_count_survives_a_rebuild(tmp_path, write_txt):
    source = _tiny_recording(write_txt)
    prepare([source], tmp_path / "c", split_rule="cslstm")
    cache = TrajectoryCache.open(tmp_path / "c")
    first = evaluate(ConstantVelocity(), cache, partition="test", n_boot=10)["test_evaluations"]
    prepare([source], tmp_path / "c", split_rule="cslstm", force=True)
    again = evaluate(ConstantVelocity(), TrajectoryCache.open(tmp_path / "c"), partition="test", n_boot=10)
    assert (first, again["test_evaluations"]) == (1, 2)


def test_a_damaged_cache_is_refused_by_its_manifest(tmp_path, head_txt):
    from ded.data.cache import TrajectoryCache, prepare
    from ded.errors import DedError

    meta = prepare([head_txt], tmp_path / "cache")
    assert set(meta["manifest"]) >= {"positions", "lane_id"}
    TrajectoryCache.open(tmp_path / "cache")  # intact: opens
    path = tmp_path / "cache" / "positions.npy"
    data = bytearray(path.read_bytes())
    data[-5] ^= 0xFF  # one flipped byte
    path.write_bytes(bytes(data))
    with pytest.raises(DedError, match="positions.npy: its checksum differs"):
        TrajectoryCache.open(tmp_path / "cache")
    path.write_bytes(bytes(data[:-100]))  # truncated
    with pytest.raises(DedError, match="positions.npy: .* bytes where the cache's manifest says"):
        TrajectoryCache.open(tmp_path / "cache")


def test_prepare_killed_at_any_moment_leaves_no_cache_to_trust(tmp_path, partial_csv):
    """`ded prepare` SIGKILLed at several moments: afterwards the --out folder is either absent or the
    earlier complete cache, never a partial one; leftovers of the killed writer are swept by the next run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from ded.data.cache import TrajectoryCache

    out = tmp_path / "cache"
    command = [sys.executable, "-m", "ded.cli", "prepare", str(partial_csv), "--out", str(out), "--force"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    assert subprocess.run(command, env=env, capture_output=True).returncode == 0
    first = TrajectoryCache.open(out).meta["key"]
    for delay in (0.3, 0.8, 1.4, 2.0, 2.6):
        process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        process.send_signal(signal.SIGKILL)
        process.wait()
        if out.exists():  # the earlier cache or the new complete one: both open and verify
            assert TrajectoryCache.open(out).meta["key"] == first
    assert subprocess.run(command, env=env, capture_output=True).returncode == 0
    TrajectoryCache.open(out)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".cache.")] == []


def test_vehicle_sizes_and_classes_are_kept_and_an_older_cache_without_them_is_rebuilt(tmp_path, write_txt):
    path = _tiny_recording(write_txt)
    meta = prepare([path], tmp_path / "cache")
    cache = TrajectoryCache.open(tmp_path / "cache")
    # the fixture's rows are 15 ft long, 6 ft wide, class 2
    np.testing.assert_allclose(cache.arrays["track_length_m"], 15.0 * FEET_TO_METRES, rtol=1e-6)
    np.testing.assert_allclose(cache.arrays["track_width_m"], 6.0 * FEET_TO_METRES, rtol=1e-6)
    assert (np.asarray(cache.arrays["track_class"]) == 2).all()
    batch = next(iter(scene_loader(SceneDataset(cache, "all", stride=10), batch_size=2)))
    assert np.isclose(batch.lengths()[batch.agent_valid].numpy(), 15.0 * FEET_TO_METRES).all()
    # a cache written before the sizes: read as unknown, and prepare rebuilds it under the same key
    for name in ("track_length_m", "track_width_m", "track_class"):
        (tmp_path / "cache" / f"{name}.npy").unlink()
        del meta["manifest"][name]
    meta.pop("reused", None)
    (tmp_path / "cache" / "meta.json").write_text(json.dumps(meta))
    old = TrajectoryCache.open(tmp_path / "cache")
    assert np.isnan(old.arrays["track_length_m"]).all() and (old.arrays["track_class"] == -1).all()
    again = prepare([path], tmp_path / "cache")
    assert not again["reused"] and again["key"] == meta["key"]
    assert prepare([path], tmp_path / "cache")["reused"]


def test_a_cache_missing_a_size_file_is_refused_and_rebuilt(tmp_path, write_txt):
    """A cache whose manifest lists the sizes but whose file is gone is incomplete (not silently of unknown
    sizes), and `prepare` rebuilds it rather than reusing it."""
    path = _tiny_recording(write_txt)
    prepare([path], tmp_path / "cache")
    (tmp_path / "cache" / "track_class.npy").unlink()
    with pytest.raises(DedError, match="incomplete \\(track_class.npy is missing\\)"):
        TrajectoryCache.open(tmp_path / "cache")
    assert not prepare([path], tmp_path / "cache")["reused"]
    assert (np.asarray(TrajectoryCache.open(tmp_path / "cache").arrays["track_class"]) == 2).all()
