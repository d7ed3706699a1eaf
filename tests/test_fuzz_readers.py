"""Property-based fuzzing of the NGSIM readers, the highD and tracks-csv readers and the .mat reader:
whatever the bytes, a file is read or refused with ``InputFileError`` (a message naming the file);
never another exception."""

from __future__ import annotations

import numpy as np
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ded.data.mat_reader import read_cslstm_mat
from ded.data.readers import read_highd, read_ngsim, read_tracks_csv
from ded.errors import DedError

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
number = st.one_of(st.integers(-5, 3000).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.sampled_from(["", "x", "1e400", "-0", "0x1F", "nan", "1,5", "\t"]))
classic_line = st.lists(number, min_size=0, max_size=20).map(" ".join)
csv_line = st.lists(number, min_size=0, max_size=8).map(",".join)


def refused_or_read(path) -> None:
    try:
        recordings = read_ngsim(path)
    except DedError as error:
        assert str(path) in str(error)
        return
    for recording in recordings:  # what is read is well-formed
        assert len(recording.vehicle_id) == len(recording.frame) == len(recording.x_m) == len(recording.y_m)
        assert np.isfinite(recording.x_m).all() and np.isfinite(recording.y_m).all()


@FUZZ
@given(lines=st.lists(classic_line, min_size=0, max_size=12))
def test_classic_text_is_read_or_refused(tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("fuzz") / "f.txt"
    path.write_text("\n".join(lines) + "\n")
    refused_or_read(path)


@FUZZ
@given(header=st.lists(st.sampled_from(["Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "Global_Time", "Lane_ID",
                                        "Location", "Other", ""]), min_size=1, max_size=8),
       rows=st.lists(csv_line, min_size=0, max_size=10))
def test_modern_csv_is_read_or_refused(tmp_path_factory, header, rows):
    path = tmp_path_factory.mktemp("fuzz") / "f.csv"
    path.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")
    refused_or_read(path)


@FUZZ
@given(data=st.binary(min_size=0, max_size=600))
def test_arbitrary_bytes_are_read_or_refused(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "f.txt"
    path.write_bytes(data)
    refused_or_read(path)


arrays = st.one_of(
    st.integers(0, 4).flatmap(lambda n: st.lists(st.floats(-1e3, 1e3), min_size=n * 47, max_size=n * 47).map(
        lambda v, n=n: np.asarray(v, dtype=np.float32).reshape(n, 47))),
    st.lists(st.floats(allow_nan=True), min_size=0, max_size=30).map(lambda v: np.asarray(v, dtype=np.float64)),
    st.text(max_size=10),
    st.integers(-3, 3).map(lambda v: np.full((2, 3), v, dtype=np.int32)),
)


@FUZZ
@given(traj=arrays, tracks=arrays, extra=st.booleans())
def test_mat_files_are_read_or_refused(tmp_path_factory, traj, tracks, extra):
    path = tmp_path_factory.mktemp("fuzz") / "TrainSet.mat"
    content = {"traj": traj, "tracks": tracks}
    if extra:
        content.pop("tracks")
    scipy.io.savemat(path, content)
    try:
        read_cslstm_mat([path])
    except DedError as error:
        assert str(path) in str(error)


highd_number = st.one_of(st.integers(-5, 400).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.sampled_from(["", "x", "1e400", "-0", "nan", "1;5", "\t"]))
highd_row = st.lists(highd_number, min_size=0, max_size=9).map(",".join)
HIGHD_NAMES = ["frame", "id", "x", "y", "width", "height", "laneId", "xVelocity", ""]


def well_formed(recordings) -> None:
    for r in recordings:
        assert len(r.vehicle_id) == len(r.frame) == len(r.x_m) == len(r.y_m) == len(r.lane_id)
        assert np.isfinite(r.x_m).all() and np.isfinite(r.y_m).all()
        assert (r.frame % r.frame_step == 0).all()


@FUZZ
@given(header=st.lists(st.sampled_from(HIGHD_NAMES), min_size=1, max_size=9), rows=st.lists(highd_row, max_size=10),
       directions=st.lists(st.sampled_from(["1", "2", "0", "x", ""]), min_size=0, max_size=5),
       rate=st.sampled_from(["25", "10", "12", "x", ""]), markings=st.sampled_from(["1;4;8", "", "8;4", "a;b"]))
def test_highd_files_are_read_or_refused(tmp_path_factory, header, rows, directions, rate, markings):
    folder = tmp_path_factory.mktemp("fuzz")
    tracks = folder / "07_tracks.csv"
    tracks.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")
    (folder / "07_tracksMeta.csv").write_text("id,drivingDirection\n" + "".join(
        f"{i},{d}\n" for i, d in enumerate(directions)))
    (folder / "07_recordingMeta.csv").write_text(
        f"id,frameRate,upperLaneMarkings,lowerLaneMarkings\n7,{rate},{markings},10;14;18\n")
    try:
        well_formed(read_highd(tracks))
    except DedError as error:
        assert str(folder) in str(error)


@FUZZ
@given(header=st.lists(st.sampled_from(["id", "frame", "time_s", "x", "y", "lane", "length", "other", ""]),
                       min_size=1, max_size=8), rows=st.lists(highd_row, max_size=10), fps=st.sampled_from([25, 10, 5, 7]))
def test_tracks_csv_is_read_or_refused(tmp_path_factory, header, rows, fps):
    path = tmp_path_factory.mktemp("fuzz") / "t.csv"
    path.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")
    try:
        well_formed(read_tracks_csv(path, fps))
    except DedError as error:
        assert str(path) in str(error)
