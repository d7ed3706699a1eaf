"""highD's layout both ways: ``ded convert --to highd`` writes it, ``ded prepare`` reads it, and an
independent reader of the published layout (lxd-io) reads the same tracks from the same files; the
protocol's windows at 25 Hz are NGSIM's at 10 Hz (the same targets and errors at the same times)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import synthetic_highway
from ded.cli import main
from ded.data.cache import TrajectoryCache, prepare
from ded.data.highd_writer import to_highd
from ded.data.inputs import read_inputs
from ded.data.readers import read_highd
from ded.data.scenes import SceneDataset, collate_scenes


@pytest.fixture(scope="module")
def highd_files(tmp_path_factory):
    """Two synthetic 10 Hz highways (classic NGSIM text), and the two as one 25 Hz highD recording."""
    folder = tmp_path_factory.mktemp("highd")
    texts = []
    for seed in (0, 1):
        path = folder / f"synthetic-{seed}.txt"
        path.write_text("\n".join(synthetic_highway(n_vehicles=14, frames=260, seed=seed)) + "\n")
        texts.append(path)
    data = folder / "highD-dataset-v1.0" / "data"
    to_highd(read_inputs(texts), data, fps=25, both_directions=True)
    return texts, data


def test_the_writer_writes_highds_four_files_with_the_published_columns(highd_files):
    _, data = highd_files
    assert sorted(p.name for p in data.iterdir()) == ["01_highway.png", "01_recordingMeta.csv", "01_tracks.csv",
                                                      "01_tracksMeta.csv"]
    header = (data / "01_tracks.csv").read_text().splitlines()[0]
    assert header == ("frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,"
                      "backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,"
                      "leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId")
    meta = (data / "01_recordingMeta.csv").read_text().splitlines()
    assert meta[0].split(",")[:2] == ["id", "frameRate"] and meta[1].split(",")[1] == "25"


def test_lxd_io_reads_the_same_tracks_as_our_reader(highd_files):
    lxd_io = pytest.importorskip("lxd_io")
    _, data = highd_files
    recording = lxd_io.Dataset(data.parent).get_recording(1)
    ours = {r.details["driving_direction"]: r for r in read_highd(data / "01_tracks.csv", every_frame=True)}
    assert set(ours) == {1, 2}
    ids = sorted(set(ours[1].vehicle_id.tolist()) | set(ours[2].vehicle_id.tolist()))
    assert ids == sorted(recording.track_ids)  # the same vehicles
    upper = len(ours[1].details["lane_markings_m"])
    for track_id in recording.track_ids:
        track = recording.get_track(track_id)
        direction = track.get_meta_data("drivingDirection")
        mine = ours[direction]
        rows = mine.vehicle_id == track_id
        np.testing.assert_array_equal(mine.frame[rows], track.get_data("frame"))  # the same frames
        centre = track.get_local_trajectory()  # (n, 2) image x, y of the box centre, metres
        details = mine.details
        expected_x = details["sign"] * (centre[:, 1] - details["lateral_origin_m"])
        expected_y = details["sign"] * centre[:, 0]
        np.testing.assert_allclose(mine.x_m[rows], expected_x, atol=1e-6, rtol=0)  # the same positions
        np.testing.assert_allclose(mine.y_m[rows], expected_y, atol=1e-6, rtol=0)
        lane = track.get_data("laneId")
        # laneId counts from the top (1 + the lines above); ours is 1 at the median-side lane
        expected_lane = lane - upper - 1 if direction == 2 else upper - lane + 1
        np.testing.assert_array_equal(mine.lane_id[rows], expected_lane)  # the same lanes


def test_the_round_trip_keeps_positions_lanes_and_vehicles(highd_files):
    texts, data = highd_files
    source = read_inputs(texts)
    back = {r.details["driving_direction"]: r for r in read_highd(data / "01_tracks.csv")}
    lower, upper = back[2], back[1]
    # 10 Hz frame 2k is 25 Hz frame 5k: the 5 Hz grid's rows are the source's even frames, to 0.1 mm
    first = source[0]
    even = first.frame % 2 == 0
    np.testing.assert_array_equal(lower.frame, first.frame[even] * 5 // 2)
    np.testing.assert_array_equal(lower.vehicle_id, first.vehicle_id[even])
    np.testing.assert_array_equal(lower.lane_id, first.lane_id[even])
    np.testing.assert_allclose(lower.x_m, first.x_m[even], atol=2e-4)
    np.testing.assert_allclose(lower.y_m, first.y_m[even], atol=2e-4)
    second = source[1]
    even = second.frame % 2 == 0
    assert upper.vehicle_id.min() > first.vehicle_id.max()  # shifted above the first's ids
    np.testing.assert_array_equal(upper.vehicle_id - first.vehicle_id.max(), second.vehicle_id[even])
    np.testing.assert_allclose(upper.x_m, second.x_m[even], atol=2e-4)
    shift = upper.y_m - second.y_m[even]  # the upper carriageway travels -x: y comes back shifted by a constant
    np.testing.assert_allclose(shift, shift[0], atol=4e-4)


def test_a_25_hz_cache_scores_as_the_10_hz_one_at_the_same_times(highd_files, tmp_path):
    from ded.evaluation.evaluate import evaluate
    from ded.evaluation.untrained import build_untrained

    texts, data = highd_files
    prepare(texts, tmp_path / "ngsim")
    prepare([data.parent], tmp_path / "highd")  # a folder of recordings (its data/)
    ngsim, highd = TrajectoryCache.open(tmp_path / "ngsim"), TrajectoryCache.open(tmp_path / "highd")
    assert highd.meta["format_version"] == 2 and ngsim.meta["format_version"] == 1
    assert highd.frame_rates_hz == [25, 25] and highd.frame_steps == [5, 5]
    # highD's positions are centres: the scenes say so (the footprints of ded.models.overlaps), NGSIM's are not
    assert collate_scenes([SceneDataset(highd, "all", stride=10)[0]]).centre_positions.tolist() == [True]
    assert collate_scenes([SceneDataset(ngsim, "all", stride=10)[0]]).centre_positions.tolist() == [False]
    # anchors every 0.2 s at 25 Hz (stride 2 = 0.2 s) are NGSIM's even frames; stride 10 is 1 s on both
    for stride in (2, 10):
        a = SceneDataset(ngsim, "all", stride=stride)
        b = SceneDataset(highd, "all", stride=stride)
        np.testing.assert_array_equal(np.sort(b.anchor_frame[b.anchor_recording == 1]) * 2 // 5,
                                      np.sort(a.anchor_frame[a.anchor_recording == 0]))
    assert SceneDataset(highd, "all", stride=1).anchor_frame.tolist() == SceneDataset(highd, "all", stride=2
                                                                                      ).anchor_frame.tolist()
    model_a, model_b = build_untrained("cv", ngsim), build_untrained("cv", highd)
    on_ngsim = evaluate(model_a, ngsim, partition="all", stride=2, n_boot=10)
    on_highd = evaluate(model_b, highd, partition="all", stride=1, n_boot=10)
    assert on_highd["n_targets"] == on_ngsim["n_targets"] > 1000
    np.testing.assert_allclose(on_highd["rmse_m"], on_ngsim["rmse_m"], atol=1e-3)


def test_a_cache_converts_back_to_highd_and_prepares_to_the_same_targets(highd_files, tmp_path, capsys):
    _, data = highd_files
    assert main(["prepare", str(data / "01_tracks.csv"), "--out", str(tmp_path / "first")]) == 0
    assert main(["convert", str(tmp_path / "first"), "--to", "highd", "--out", str(tmp_path / "again")]) == 0
    assert "drivingDirection 1+2" in capsys.readouterr().out  # both carriageways back into one recording
    assert main(["prepare", str(tmp_path / "again"), "--out", str(tmp_path / "second")]) == 0
    first, second = (TrajectoryCache.open(tmp_path / name).meta["counts"] for name in ("first", "second"))
    assert first["partitions"] == second["partitions"]


def test_the_readmes_tracks_example_prepares(tmp_path, capsys):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    example = readme.split("cat > mine.csv <<'CSV'\n", 1)[1].split("\nCSV\n", 1)[0]
    assert len(example.splitlines()) == 5  # the README's five-line example, as printed there
    path = tmp_path / "mine.csv"
    path.write_text(example + "\n")
    assert main(["prepare", str(path), "--layout", "tracks", "--fps", "10", "--out", str(tmp_path / "c")]) == 0
    cache = TrajectoryCache.open(tmp_path / "c")
    assert cache.meta["counts"]["rows"] == 4 and cache.meta["recordings"][0]["layout"] == "tracks"
    assert np.asarray(cache.arrays["positions"]).tolist()[1] == pytest.approx([1.8, 1.2])


def test_a_tracks_csv_in_seconds_at_25_hz_is_the_highd_cache(highd_files, tmp_path):
    _, data = highd_files
    recording = read_highd(data / "01_tracks.csv", every_frame=True)[0]
    path = tmp_path / "seconds.csv"
    rows = np.column_stack([recording.vehicle_id, recording.frame / 25.0, recording.x_m, recording.y_m,
                            recording.lane_id])
    np.savetxt(path, rows, delimiter=",", header="id,time_s,x,y,lane", comments="", fmt=["%d", "%.4f", "%.6f",
                                                                                             "%.6f", "%d"])
    (got,) = read_inputs([path], layout="tracks", fps=25)
    kept = recording.frame % 5 == 0
    np.testing.assert_array_equal(got.frame, recording.frame[kept])
    np.testing.assert_allclose(got.y_m, recording.y_m[kept], atol=1e-6)
    assert got.frame_rate_hz == 25 and got.frame_step == 5


def test_export_mat_refuses_a_25_hz_cache(highd_files, tmp_path, capsys):
    _, data = highd_files
    assert main(["prepare", str(data), "--out", str(tmp_path / "c")]) == 0
    assert "frame rate 25 Hz (every 5th frame kept: the 5 Hz grid)" in capsys.readouterr().out
    assert main(["export-mat", "--data", str(tmp_path / "c"), "--out", str(tmp_path / "mat")]) == 2
    assert "holds 10 Hz NGSIM frames only" in capsys.readouterr().err
    assert not (tmp_path / "mat").exists()


def test_highd_recordings_written_back_keep_their_own_positions(highd_files, tmp_path):
    """Recordings read from highD (the upper carriageway with y = -x <= 0) written as highD again are the
    same tracks at the same positions, on both carriageways: no shift along the road."""
    _, data = highd_files
    first = read_highd(data / "01_tracks.csv")
    to_highd(first, tmp_path / "again", fps=25)
    second = read_highd(sorted((tmp_path / "again").glob("*_tracks.csv"))[0])
    by_direction = {r.details["driving_direction"]: r for r in second}
    for recording in first:
        back = by_direction[recording.details["driving_direction"]]
        np.testing.assert_array_equal(back.vehicle_id, recording.vehicle_id)
        np.testing.assert_array_equal(back.frame, recording.frame)
        np.testing.assert_allclose(back.y_m, recording.y_m, atol=2e-4)
        np.testing.assert_allclose(back.x_m, recording.x_m, atol=2e-4)


def test_a_25_hz_replay_is_timed_by_its_anchors_spacing(highd_files, tmp_path):
    """A 25 Hz recording's anchors are every 5th frame: the replay's frames are 0.2 s apart and play in
    real time at 5 per second, as the 10 Hz recording of the same traffic every 2nd frame."""
    from ded.viz.replay import plot_replay

    texts, data = highd_files
    prepare(texts[:1], tmp_path / "ngsim")
    prepare([data.parent], tmp_path / "highd")
    ngsim, highd = TrajectoryCache.open(tmp_path / "ngsim"), TrajectoryCache.open(tmp_path / "highd")
    slow = plot_replay(ngsim, tmp_path / "ngsim.gif", None, start=100, seconds=1.0, every=2)
    fast = plot_replay(highd, tmp_path / "highd.gif", None, recording=highd.recording_names[1], start=250,
                       seconds=1.0, every=5)
    for shown in (slow, fast):
        assert shown["frames"] == 6 and shown["seconds_per_frame"] == pytest.approx(0.2)
        assert shown["frames_per_second"] == pytest.approx(5.0)
    # every 2nd 25 Hz frame asked for: only the anchors among them are shown, 0.4 s apart
    sparse = plot_replay(highd, tmp_path / "sparse.gif", None, recording=highd.recording_names[1], start=250,
                         seconds=2.0, every=2)
    assert sparse["seconds_per_frame"] == pytest.approx(0.4) and sparse["frames"] == 6
