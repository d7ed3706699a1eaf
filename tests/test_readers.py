"""Both NGSIM readers, on the real sample and on tiny files, including every kind of bad input."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from conftest import classic_rows, straight_vehicle
from ded.data.readers import read_ngsim
from ded.errors import InputFileError
from ded.units import FEET_TO_METRES


def test_classic_txt_real_sample(head_txt):
    (recording,) = read_ngsim(head_txt)
    assert recording.name == "us101-0750am-0805am-head"
    assert recording.num_rows == 65_535
    assert recording.num_vehicles == 149
    assert recording.time_offset_ms == 1_118_846_978_900
    # first line of the file: 2 13 437 1118846980200 16.467 35.381 ...
    assert recording.vehicle_id[0] == 2 and recording.frame[0] == 13
    assert recording.x_m[0] == pytest.approx(16.467 * FEET_TO_METRES)
    assert recording.y_m[0] == pytest.approx(35.381 * FEET_TO_METRES)
    assert set(np.unique(recording.lane_id)) <= set(range(1, 9))
    assert recording.frame.min() == 8 and recording.frame.max() == 1144


def test_modern_csv_real_sample(partial_csv):
    (recording,) = read_ngsim(partial_csv)
    assert recording.location == "us-101"
    assert recording.num_rows == 210_581
    assert recording.num_vehicles == 414
    assert recording.time_offset_ms == 1_118_846_978_900
    assert (recording.lane_id == -1).sum() == 145_046  # empty Lane_ID cells are unknown, not errors


def test_every_txt_row_is_in_the_csv(head_txt, partial_csv):
    (txt,) = read_ngsim(head_txt)
    (csv,) = read_ngsim(partial_csv)
    key_csv = pd.MultiIndex.from_arrays([csv.vehicle_id, csv.frame])
    position = key_csv.get_indexer(pd.MultiIndex.from_arrays([txt.vehicle_id, txt.frame]))
    assert (position >= 0).all()
    np.testing.assert_array_equal(csv.x_m[position], txt.x_m)
    np.testing.assert_array_equal(csv.y_m[position], txt.y_m)
    np.testing.assert_array_equal(csv.lane_id[position], txt.lane_id)
    # and the raw columns too, all 18 of them, row for row
    raw_txt = pd.read_csv(head_txt, sep=r"\s+", header=None)
    raw_csv = pd.read_csv(partial_csv).set_index(["Vehicle_ID", "Frame_ID"])
    columns = ["Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X", "Global_Y", "v_length",
               "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding", "Following",
               "Space_Headway", "Time_Headway"]
    matched = raw_csv.loc[list(zip(raw_txt[0], raw_txt[1], strict=True)), columns].to_numpy(dtype=float)
    np.testing.assert_array_equal(matched, raw_txt.iloc[:, 2:].to_numpy(dtype=float))


def test_csv_with_several_recordings_is_split(tmp_path):
    header = "Vehicle_ID,Frame_ID,Global_Time,Local_X,Local_Y,Lane_ID,Location,Extra"
    rows = [header]
    for location, base in (("us-101", 1_000_000_000_000), ("us-101", 1_000_000_900_000), ("i-80", 2_000_000_000_000),
                           ("peachtree", 3_000_000_000_000)):
        for f in range(10, 15):
            rows.append(f"1,{f},{base + 100 * f},12.0,{f * 3.0},2,{location},junk")
    path = tmp_path / "all.csv"
    path.write_text("\n".join(rows) + "\n")
    recordings = read_ngsim(path)
    assert len(recordings) == 4
    assert len({r.name for r in recordings}) == 4  # vehicle 1 exists in each: keys are per recording
    assert sorted(r.location for r in recordings) == ["i-80", "peachtree", "us-101", "us-101"]
    assert {r.num_rows for r in recordings} == {5}
    kept = read_ngsim(path, locations=("us-101", "i-80"))
    assert sorted(r.location for r in kept) == ["i-80", "us-101", "us-101"]


def test_csv_columns_found_by_name_in_any_order(tmp_path):
    path = tmp_path / "shuffled.csv"
    path.write_text("local_y,LOCAL_X,frame_id,vehicle_id\n10.0,3.0,5,7\n11.0,3.0,6,7\n")
    (recording,) = read_ngsim(path)
    assert recording.frame.tolist() == [5, 6] and recording.vehicle_id.tolist() == [7, 7]
    assert recording.y_m.tolist() == pytest.approx([10 * FEET_TO_METRES, 11 * FEET_TO_METRES])
    assert recording.lane_id.tolist() == [-1, -1] and recording.time_offset_ms is None


def test_rows_are_sorted_by_vehicle_then_frame(write_txt):
    lines = straight_vehicle(5, 100, 3, 30.0) + straight_vehicle(2, 50, 3, 30.0)
    (recording,) = read_ngsim(write_txt(lines[::-1]))
    assert recording.vehicle_id.tolist() == [2, 2, 2, 5, 5, 5]
    assert recording.frame.tolist() == [50, 51, 52, 100, 101, 102]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "empty"),
        ("\n\n   \n", "empty"),
        ("Vehicle_ID,Frame_ID,Local_X,Local_Y\n", "no data rows"),
        ("Vehicle_ID,Frame_ID,Local_Y\n1,2,3\n", "no Local_X column"),
        ("1 2 3\n", "required column Local_X"),
    ],
)
def test_empty_and_missing_columns(tmp_path, content, message):
    path = tmp_path / ("bad.csv" if "," in content else "bad.txt")
    path.write_text(content)
    with pytest.raises(InputFileError, match=message) as info:
        read_ngsim(path)
    assert str(path) in str(info.value)


def test_unparsable_row_names_file_and_line(write_txt):
    lines = straight_vehicle(1, 10, 5, 30.0)
    lines[3] = lines[3].replace(lines[3].split()[5], "abc", 1)
    path = write_txt(lines)
    with pytest.raises(InputFileError, match=r"line 4: column Local_Y holds 'abc'") as info:
        read_ngsim(path)
    assert str(path) in str(info.value)


def test_unparsable_csv_row_counts_the_header(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("Vehicle_ID,Frame_ID,Local_X,Local_Y\n1,1,2.0,3.0\n1,2,x2,3.0\n")
    with pytest.raises(InputFileError, match=r"line 3: column Local_X holds 'x2'"):
        read_ngsim(path)


def test_ragged_row(tmp_path):
    path = tmp_path / "ragged.csv"
    path.write_text("Vehicle_ID,Frame_ID,Local_X,Local_Y\n1,1,2.0,3.0\n1,2,2.0,3.0,9,9\n")
    with pytest.raises(InputFileError, match=r"line 3: expected 4 comma-separated fields \(as in the header\), found 6"):
        read_ngsim(path)


@pytest.mark.parametrize("change, found", [(" 7 7", 20), ("-cut", 17)])
def test_ragged_classic_row(write_txt, change, found):
    """The classic reader parses only its columns, so a row with extra or missing trailing fields
    (even where none of the read columns lies) is found by the separate field count."""
    lines = straight_vehicle(1, 10, 5, 30.0)
    lines[2] = lines[2] + change if change != "-cut" else lines[2].rsplit(" ", 1)[0]
    with pytest.raises(InputFileError, match=rf"line 3: expected 18 whitespace-separated fields "
                                             rf"\(as on the first line\), found {found}"):
        read_ngsim(write_txt(lines))


def test_line_breaks_as_pandas_ends_lines(write_txt, tmp_path):
    """A lone CR ends a line, as it does for pandas: a file with old-Mac line breaks reads as the LF
    one does, and a CR inside a row is that row cut short (named), not a silently shifted extra row."""
    lines = straight_vehicle(1, 10, 5, 30.0)
    (expected,) = read_ngsim(write_txt(lines))
    mac = tmp_path / "mac.txt"
    mac.write_bytes(("\r".join(lines) + "\r").encode())
    (got,) = read_ngsim(mac)
    assert np.array_equal(got.frame, expected.frame) and np.array_equal(got.y_m, expected.y_m)
    fields = lines[2].split()
    lines[2] = " ".join(fields[:7]) + "\r" + " ".join(fields[7:])
    with pytest.raises(InputFileError, match=r"line 3: expected 18 whitespace-separated fields .* found 7"):
        read_ngsim(write_txt(lines, name="cut.txt"))


@pytest.mark.parametrize("separator", [",", r"\s+"])
def test_field_count_across_chunk_boundaries(tmp_path, separator):
    """The vectorised count equals a line split whatever the chunk size (fields cut by a chunk end,
    blank lines, CRLF, leading blanks, no final newline), and names the same first bad line."""
    from ded.data.readers.text_checks import check_field_counts as _check_field_counts

    rng = np.random.default_rng(0)
    lines = []
    for _ in range(300):
        fields = [f"{rng.uniform(-1e3, 1e3):.{rng.integers(0, 4)}f}" for _ in range(5)]
        if separator == ",":
            lines.append(",".join(fields))
        else:
            gaps = [" " * int(rng.integers(1, 4)) if rng.random() < 0.8 else "\t" for _ in range(4)]
            lead = " " * int(rng.integers(0, 3))
            lines.append(lead + "".join(f + g for f, g in zip(fields, gaps + [""], strict=True)))
    for i in rng.choice(len(lines), 20, replace=False):
        lines[int(i)] = ""  # blank lines are skipped
    good = tmp_path / "good.txt"
    good.write_bytes(("\r\n".join(lines)).encode())  # CRLF, no newline at the end
    for chunk in (1, 7, 64, 1 << 24):
        _check_field_counts(good, 5, separator, chunk_bytes=chunk)
    bad_lines = list(lines)
    first_bad = next(i for i in range(150, 300) if bad_lines[i])
    bad_lines[first_bad] += ",9" if separator == "," else " 9"
    bad = tmp_path / "bad.txt"
    bad.write_bytes(("\n".join(bad_lines) + "\n").encode())
    for chunk in (1, 13, 1 << 24):
        with pytest.raises(InputFileError, match=rf"line {first_bad + 1}: expected 5 .* found 6"):
            _check_field_counts(bad, 5, separator, chunk_bytes=chunk)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_coordinates(write_txt, value):
    lines = straight_vehicle(1, 10, 5, 30.0)
    fields = lines[2].split()
    fields[4] = value
    lines[2] = " ".join(fields)
    with pytest.raises(InputFileError, match=r"line 3: column Local_X holds .*expected a finite number"):
        read_ngsim(write_txt(lines))


def test_empty_required_cell_in_csv(tmp_path):
    path = tmp_path / "hole.csv"
    path.write_text("Vehicle_ID,Frame_ID,Local_X,Local_Y\n1,1,2.0,3.0\n1,2,,3.0\n")
    with pytest.raises(InputFileError, match=r"line 3: column Local_X holds an empty value"):
        read_ngsim(path)


def test_duplicated_vehicle_frame(write_txt):
    lines = straight_vehicle(1, 10, 5, 30.0) + classic_rows(1, [12], 3.0, 4.0)
    with pytest.raises(InputFileError, match=r"lines 3 and 6: vehicle 1 appears twice at frame 12"):
        read_ngsim(write_txt(lines))


def test_binary_and_missing_files(tmp_path):
    binary = tmp_path / "model.pt"
    binary.write_bytes(b"PK\x03\x04\x00\x00\x01\x02" * 100)
    with pytest.raises(InputFileError, match="binary"):
        read_ngsim(binary)
    with pytest.raises(InputFileError, match="no such file"):
        read_ngsim(tmp_path / "nope.txt")
    with pytest.raises(InputFileError, match="is a folder"):
        read_ngsim(tmp_path)


def test_reader_is_vectorised_on_a_large_file(tmp_path):
    """1.2 M rows parse in seconds (the benchmark script times it; here we only check it works)."""
    n_vehicles, frames = 1200, 1000
    vehicle = np.repeat(np.arange(1, n_vehicles + 1), frames)
    frame = np.tile(np.arange(frames), n_vehicles)
    table = np.column_stack([vehicle, frame, np.full_like(frame, frames), 1_000_000 + 100 * frame,
                             np.full(len(frame), 12.0), frame * 3.0] + [np.zeros(len(frame))] * 12)
    path = tmp_path / "big.txt"
    np.savetxt(path, table, fmt="%g")
    (recording,) = read_ngsim(path)
    assert recording.num_rows == 1_200_000 and recording.num_vehicles == n_vehicles


def test_csv_with_a_byte_order_mark(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes("\ufeffVehicle_ID,Frame_ID,Local_X,Local_Y\n1,1,2.0,3.0\n".encode())
    (recording,) = read_ngsim(path)
    assert recording.vehicle_id.tolist() == [1]


def test_empty_location_cells_are_not_a_benchmark_location(tmp_path):
    path = tmp_path / "mixed.csv"
    path.write_text("Vehicle_ID,Frame_ID,Local_X,Local_Y,Location\n1,1,2.0,3.0,us-101\n1,1,2.0,3.0,\n")
    assert [r.location for r in read_ngsim(path, locations=("us-101", "i-80"))] == ["us-101"]
    assert sorted(str(r.location) for r in read_ngsim(path)) == ["None", "us-101"]
