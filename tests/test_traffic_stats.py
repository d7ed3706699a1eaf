"""Traffic statistics from positions, and their distances: exact on scripted files, sane on real NGSIM."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import classic_rows, straight_vehicle, synthetic_highway
from ded.data.readers import read_ngsim
from ded.sim.traffic_compare import compare
from ded.sim.traffic_stats import SAMPLE_KEYS, traffic_statistics
from ded.units import FEET_TO_METRES

SPEED_FT_S = 50.0  # 5.000 ft a frame: exact in the files' three decimals


def _stats(write_txt, lines, **kwargs) -> dict:
    (recording,) = read_ngsim(write_txt(lines))
    return traffic_statistics(recording, **kwargs)


def test_speed_of_a_constant_speed_vehicle_is_exact(write_txt):
    stats = _stats(write_txt, straight_vehicle(1, 0, 100, SPEED_FT_S))
    expected = SPEED_FT_S * FEET_TO_METRES
    assert stats["speed_values"] == 98  # the first and last frame have no central difference
    assert stats["speed_percentiles_mps"] == pytest.approx(dict.fromkeys(stats["speed_percentiles_mps"], expected))
    assert stats["speed_mean_mps"] == pytest.approx(expected)
    assert stats["share_below_15_mps"] == 0.0  # 15.24 m/s
    assert stats["accel_long_percentiles_mps2"]["p95"] == pytest.approx(0.0, abs=1e-9)
    assert stats["rows"] == 100 and stats["vehicles"] == 1 and stats["frames"] == 100


def test_headways_at_a_known_gap_are_exact(write_txt):
    gap_ft = 100.0
    lines = straight_vehicle(1, 0, 60, SPEED_FT_S) + straight_vehicle(2, 0, 60, SPEED_FT_S, y0_ft=gap_ft)
    frames = np.arange(60)
    lines += classic_rows(3, frames, 24.0, 30.0 + SPEED_FT_S * frames / 10.0, lane=3)  # between them, next lane
    stats = _stats(write_txt, lines)
    assert stats["headway_pairs"] == 60
    gap_m = gap_ft * FEET_TO_METRES
    assert stats["space_headway_percentiles_m"] == pytest.approx(dict.fromkeys(stats["space_headway_percentiles_m"], gap_m))
    assert stats["time_headway_pairs"] == 58  # the follower's speed is unknown at its first and last frame
    assert stats["time_headway_percentiles_s"]["p5"] == pytest.approx(2.0)
    assert stats["time_headway_percentiles_s"]["p95"] == pytest.approx(2.0)


def test_a_scripted_lane_change_counts_once_over_the_right_distance(write_txt):
    frames = np.arange(100)
    y_ft = SPEED_FT_S * frames / 10.0
    x_ft = np.where(frames < 50, 6.0, 18.0)
    lines = classic_rows(1, frames[:50], x_ft[:50], y_ft[:50], lane=1)
    lines += classic_rows(1, frames[50:], x_ft[50:], y_ft[50:], lane=2)
    stats = _stats(write_txt, lines)
    assert stats["lane_changes"] == 1
    assert stats["vehicle_km"] == pytest.approx(99 * 5.0 * FEET_TO_METRES / 1000.0)
    assert stats["lane_changes_per_vehicle_km"] == pytest.approx(1000.0 / (495.0 * FEET_TO_METRES))
    assert stats["lane_known_share"] == 1.0


def test_constant_velocity_has_zero_residual(write_txt):
    lines = straight_vehicle(1, 0, 120, SPEED_FT_S) + straight_vehicle(2, 5, 90, 30.0, x_ft=24.0)
    stats = _stats(write_txt, lines)
    assert stats["cv_targets"] == (120 - 80) + (90 - 80)
    assert stats["cv_rmse_m"] == pytest.approx([0.0] * 5, abs=1e-9)
    for key in ("cv_residual_along_m", "cv_residual_across_m"):
        assert np.abs(stats["samples"][key]).max() < 1e-9


def test_compare_with_itself_is_zero_and_met(write_txt):
    stats = _stats(write_txt, synthetic_highway(n_vehicles=30, frames=300))
    assert stats["headway_pairs"] > 0 and stats["lane_changes"] == 0 and stats["cv_targets"] > 0
    assert all(len(stats["samples"][key]) > 0 for key in SAMPLE_KEYS)
    result = compare(stats, stats)
    assert result["all_met"]
    assert {row["distance"] for row in result["rows"].values()} == {0.0}
    assert all(row["met"] in (True, None) for row in result["rows"].values())


def test_compare_flags_a_slower_set(write_txt):
    real = _stats(write_txt, synthetic_highway(n_vehicles=30, frames=300))
    slow_lines = [line for v in range(1, 4) for line in straight_vehicle(v, 0, 300, 20.0, y0_ft=60.0 * v)]
    slow = _stats(write_txt, slow_lines)
    result = compare(real, slow)
    assert not result["all_met"]
    assert result["rows"]["speed_percentiles_mps"]["met"] is False
    assert result["rows"]["speed_percentiles_mps"]["distance"] > 0.5


def test_frame_window_drops_rows_before_anything_is_computed(write_txt):
    lines = synthetic_highway(n_vehicles=15, frames=300)
    window = (100, 199)
    windowed = _stats(write_txt, lines, frames=window)
    inside = [line for line in lines if window[0] <= int(line.split()[1]) <= window[1]]
    (recording,) = read_ngsim(write_txt(inside, name="inside.txt"))
    direct = traffic_statistics(recording)
    assert windowed["frames"] == 100 and windowed["frame_window"] == [100, 199]
    assert windowed["rows"] == len(inside) < len(lines)
    for key, value in direct.items():
        if key == "samples":
            for name, sample in value.items():
                np.testing.assert_array_equal(windowed["samples"][name], sample)
        elif key not in ("frame_window", "sources"):
            assert windowed[key] == value, key


def test_pooled_recordings_add_up(write_txt):
    (a,) = read_ngsim(write_txt(straight_vehicle(1, 0, 100, SPEED_FT_S), name="a.txt"))
    (b,) = read_ngsim(write_txt(straight_vehicle(1, 0, 100, 30.0), name="b.txt"))
    pooled = traffic_statistics([a, b])
    assert pooled["vehicles"] == 2 and pooled["rows"] == 200  # vehicle 1 of each file is its own vehicle
    assert pooled["cv_targets"] == 40
    assert pooled["vehicle_km"] == pytest.approx(99 * 8.0 * FEET_TO_METRES / 1000.0)


def test_real_head_full_scene_stretch(head_txt):
    (recording,) = read_ngsim(head_txt)
    whole = traffic_statistics(recording)
    # PROTOCOL's reference figures: the CV rule here is the benchmark's
    assert whole["cv_targets"] == 53_615
    np.testing.assert_allclose(whole["cv_rmse_m"], [0.73, 1.79, 3.12, 4.77, 6.73], atol=0.006)
    stats = traffic_statistics(recording, frames=(300, 577))
    assert 4.0 < stats["cv_rmse_m"][4] < 9.0
    assert 12.0 < stats["speed_percentiles_mps"]["p50"] < 16.0
    assert 80 < stats["vehicles_per_frame"] < 120
    assert 0.5 < stats["lane_changes_per_vehicle_km"] < 2.0
    assert stats["headway_frames_skipped_unknown_lane"] == 0


def test_frames_with_an_unknown_lane_give_no_headways(write_txt):
    frames = np.arange(40)
    lines = straight_vehicle(1, 0, 40, SPEED_FT_S) + straight_vehicle(2, 0, 40, SPEED_FT_S, y0_ft=100.0)
    # a vehicle of unknown lane (-1 in the reader) present at frames 0..19: it could sit between them
    lines += classic_rows(3, frames[:20], 12.0, 50.0 + SPEED_FT_S * frames[:20] / 10.0, lane=-1)
    stats = _stats(write_txt, lines)
    assert stats["headway_frames_skipped_unknown_lane"] == 20
    assert stats["headway_pairs"] == 20
    assert stats["lane_known_share"] == pytest.approx(80 / 100)


def test_lane_statistics_count_rows_speeds_and_crossings_per_lane(write_txt):
    from ded.sim.lane_stats import lane_statistics

    # lane 2: two vehicles one after the other over 2 minutes; lane 7: one vehicle in the first minute only
    lines = (straight_vehicle(1, 0, 1200, SPEED_FT_S) + straight_vehicle(2, 0, 1200, SPEED_FT_S, y0_ft=-40.0)
             + classic_rows(3, np.arange(0, 600), 60.0, 2.5 * np.arange(600), lane=7))
    (recording,) = read_ngsim(write_txt(lines))
    lanes = lane_statistics(recording)
    assert lanes[2]["row_share"] == pytest.approx(2400 / 3000) and lanes[7]["row_share"] == pytest.approx(600 / 3000)
    assert lanes[2]["vehicles_per_frame"] == pytest.approx(2.0)
    assert lanes[2]["speed_mean_mps"] == pytest.approx(SPEED_FT_S * FEET_TO_METRES)
    assert lanes[7]["speed_mean_mps"] == pytest.approx(25.0 * FEET_TO_METRES)
    assert lanes[2]["flow_vph"] == pytest.approx(2 * 30.0)  # both cross the lane's median once in 2 minutes
    assert lanes[2]["min_rows_per_minute"] == 1200 and lanes[7]["min_rows_per_minute"] == 0  # empty minute 2
    assert lanes[5]["row_share"] == 0.0 and np.isnan(lanes[5]["speed_mean_mps"])
