"""`ded convert` (classic .txt -> the public export's 25-column csv with Location) and the modern reader's
chunked, location-filtered read (issue 12: the full NGSIM as one csv of every site)."""

from __future__ import annotations

import numpy as np
import pytest

import ded.data.readers.ngsim as readers
from conftest import synthetic_highway
from ded.cli import main
from ded.data.cache import TrajectoryCache
from ded.data.convert import MODERN_COLUMNS
from ded.data.readers import read_ngsim
from ded.data.synthetic import write_synthetic_recording


def _same(a, b) -> None:
    assert a.num_rows == b.num_rows
    for field in ("vehicle_id", "frame", "x_m", "y_m", "lane_id"):
        assert np.array_equal(getattr(a, field), getattr(b, field), equal_nan=True), field


def test_converted_csv_reads_back_as_the_classic_file_in_small_chunks_and_skips_other_sites(
        head_txt, tmp_path, monkeypatch, capsys):
    other = tmp_path / "arterial.txt"
    write_synthetic_recording(other, minutes=0.5, seed=3)
    out = tmp_path / "export.csv"
    assert main(["convert", str(head_txt), str(other), "--out", str(out), "--location", "us-101", "lankershim"]) == 0
    assert "wrote" in capsys.readouterr().out
    header = out.read_text().splitlines()[0].split(",")
    assert header == list(MODERN_COLUMNS) and len(header) == 25
    monkeypatch.setattr(readers, "CSV_CHUNK_ROWS", 7_000)  # 10 chunks for the head file's 65,535 rows, one mixed
    (classic,) = read_ngsim(head_txt)
    (highway,) = read_ngsim(out, locations=("us-101", "i-80"))
    assert highway.location == "us-101"
    _same(classic, highway)
    both = read_ngsim(out)
    assert sorted(r.location for r in both) == ["lankershim", "us-101"]
    _same(classic, next(r for r in both if r.location == "us-101"))
    # prepare skips the arterial site by default and keeps it when asked
    assert main(["prepare", str(out), "--out", str(tmp_path / "c1")]) == 0
    assert len(TrajectoryCache.open(tmp_path / "c1").recording_names) == 1
    assert main(["prepare", str(out), "--out", str(tmp_path / "c2"), "--all-locations"]) == 0
    assert len(TrajectoryCache.open(tmp_path / "c2").recording_names) == 2


def test_errors_in_a_later_chunk_name_their_line_and_other_sites_are_not_checked(tmp_path, monkeypatch):
    header = "Vehicle_ID,Frame_ID,Global_Time,Local_X,Local_Y,Lane_ID,Location"
    lines = [header]
    for frame in range(1, 21):  # lines 2..41: vehicle 1 on us-101, vehicle 2 at peachtree, alternating
        lines.append(f"1,{frame},{1_000_000 + 100 * frame},10.0,{5.0 * frame},2,us-101")
        lines.append(f"2,{frame},{2_000_000 + 100 * frame},10.0,{4.0 * frame},1,peachtree")
    kept = lines[29]
    lines[29] = "1,15,1001500,10.0,,2,us-101"  # line 30: an empty Local_Y on the kept site, in the 4th chunk
    path = tmp_path / "sites.csv"
    path.write_text("\n".join(lines) + "\n")
    monkeypatch.setattr(readers, "CSV_CHUNK_ROWS", 8)
    with pytest.raises(readers.InputFileError, match=r"line 30: column Local_Y holds an empty value"):
        read_ngsim(path, locations=("us-101",))
    lines[29] = kept
    lines[6] = "2,3,2000300,10.0,,1,peachtree"  # a fault at a site that is not read
    path.write_text("\n".join(lines) + "\n")
    (recording,) = read_ngsim(path, locations=("us-101",))
    assert recording.num_rows == 20
    # a file with rows, none at the asked locations: no recordings (prepare then names the locations)
    assert read_ngsim(path, locations=("i-80",)) == []


def test_convert_refuses_what_it_cannot_convert(tmp_path, write_txt, capsys):
    good = write_txt(synthetic_highway(n_vehicles=2, frames=40), "good.txt")
    csv = tmp_path / "already.csv"
    csv.write_text("Vehicle_ID,Frame_ID,Local_X,Local_Y\n1,1,2.0,3.0\n")
    assert main(["convert", str(csv), "--out", str(tmp_path / "x.csv")]) == 2
    assert "csv already" in capsys.readouterr().err
    ragged = write_txt(synthetic_highway(n_vehicles=2, frames=40) + ["3 1 2 3"], "ragged.txt")
    assert main(["convert", str(ragged), "--out", str(tmp_path / "y.csv")]) == 2
    err = capsys.readouterr().err
    assert "ragged.txt, line" in err and not (tmp_path / "y.csv").exists()
    assert main(["convert", str(good), str(good), "--out", str(tmp_path / "z.csv"), "--location", "a", "b", "c"]) == 2
    assert "one per file (2)" in capsys.readouterr().err
