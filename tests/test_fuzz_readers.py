"""Property-based fuzzing of every reader (NGSIM classic and csv, highD, the tracks csv, the .mat
reader), of ``convert`` and of a cache's ``meta.json`` (docs/reliability.md's contract): whatever the
bytes, a file is read (and what is read holds the ranges of ``ded.data.ranges``) or refused with a
``DedError`` naming the file; never another exception, and never a half-written output."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ded.data.mat_reader import read_cslstm_mat
from ded.data.ranges import MAX_FRAME, MAX_ID, MAX_POSITION_M
from ded.data.readers import read_highd, read_ngsim, read_tracks_csv
from ded.errors import DedError

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
EXTREME = ["1e20", "1e39", "1e12", "8.5", "-1", str(2**27), str(2**63), "1e-300", "-1e39"]
number = st.one_of(st.integers(-5, 3000).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.sampled_from(["", "x", "1e400", "-0", "0x1F", "nan", "1,5", "\t", *EXTREME]))
classic_line = st.lists(number, min_size=0, max_size=20).map(" ".join)
csv_line = st.lists(number, min_size=0, max_size=8).map(",".join)


def refused_or_read(path) -> None:
    try:
        recordings = read_ngsim(path)
    except DedError as error:
        assert str(path) in str(error)
        return
    well_formed(recordings)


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
                   st.sampled_from(["", "x", "1e400", "-0", "nan", "1;5", "\t", *EXTREME]))
highd_row = st.lists(highd_number, min_size=0, max_size=9).map(",".join)
HIGHD_NAMES = ["frame", "id", "x", "y", "width", "height", "laneId", "xVelocity", ""]


def well_formed(recordings) -> None:
    """What a reader returns holds the cache's ranges: nothing wraps, overflows, truncates or loses 1 mm."""
    for r in recordings:
        assert len(r.vehicle_id) == len(r.frame) == len(r.x_m) == len(r.y_m) == len(r.lane_id)
        assert (np.abs(r.x_m) < MAX_POSITION_M).all() and (np.abs(r.y_m) < MAX_POSITION_M).all()
        assert ((r.vehicle_id >= 0) & (r.vehicle_id <= MAX_ID)).all()
        assert ((r.frame >= 0) & (r.frame <= MAX_FRAME)).all()
        assert ((r.lane_id == -1) | ((r.lane_id >= 0) & (r.lane_id <= np.iinfo(np.int16).max))).all()
        for sizes in (r.length_m, r.width_m):
            if sizes is not None:
                assert (np.isnan(sizes) | (sizes > 0)).all()
        assert (r.frame % r.frame_step == 0).all() and 5 <= r.frame_rate_hz <= 1000


@FUZZ
@given(header=st.lists(st.sampled_from(HIGHD_NAMES), min_size=1, max_size=9), rows=st.lists(highd_row, max_size=10),
       directions=st.lists(st.sampled_from(["1", "2", "0", "x", ""]), min_size=0, max_size=5),
       rate=st.sampled_from(["25", "10", "12", "x", "", "1e9", "1e21", "1e300"]), markings=st.sampled_from(["1;4;8", "", "8;4", "a;b"]))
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
                       min_size=1, max_size=8), rows=st.lists(highd_row, max_size=10),
       fps=st.sampled_from([25, 10, 5, 7, 1e9, 1e21, 1e300]))
def test_tracks_csv_is_read_or_refused(tmp_path_factory, header, rows, fps):
    path = tmp_path_factory.mktemp("fuzz") / "t.csv"
    path.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")
    try:
        well_formed(read_tracks_csv(path, fps))
    except DedError as error:
        assert str(path) in str(error)


@FUZZ
@given(lines=st.lists(classic_line, min_size=0, max_size=12))
def test_convert_writes_a_whole_readable_csv_or_nothing(tmp_path_factory, lines):
    from ded.data.convert import to_modern_csv

    folder = tmp_path_factory.mktemp("fuzz")
    source, out = folder / "f.txt", folder / "out" / "all.csv"
    source.write_text("\n".join(lines) + "\n")
    try:
        rows = to_modern_csv([source], out, ["us-101"])
    except DedError as error:
        assert str(source) in str(error) and not out.exists()
        assert not [p for p in out.parent.iterdir() if p.name.startswith(".")] if out.parent.exists() else True
        return
    read = read_ngsim(out)  # what convert writes, ded reads: the same rows
    well_formed(read)
    assert sum(r.num_rows for r in read) == rows


JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-3, 10**20), st.floats(), st.text(max_size=6)),
                    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner,
                                                                                         max_size=3)), max_leaves=6)


@pytest.fixture(scope="module")
def cache_folder(tmp_path_factory):
    from conftest import synthetic_highway
    from ded.data.cache import prepare

    folder = tmp_path_factory.mktemp("meta")
    path = folder / "s.txt"
    path.write_text("\n".join(synthetic_highway(n_vehicles=6, frames=120)) + "\n")
    prepare([path], folder / "cache")
    return folder / "cache"


@FUZZ
@given(data=st.data())
def test_a_cache_meta_json_is_checked_before_any_field_is_used(cache_folder, tmp_path_factory, data):
    """A field dropped or replaced by any JSON value, the whole file replaced by JSON that is not an object
    or by bytes that are not UTF-8: the cache opens as it was or is refused naming meta.json."""
    import json
    import shutil

    from ded.data.cache import TrajectoryCache

    copy = tmp_path_factory.mktemp("fuzz") / "cache"
    shutil.copytree(cache_folder, copy)
    meta = json.loads((copy / "meta.json").read_text())
    how = data.draw(st.sampled_from(["drop", "replace", "whole", "bytes", "recording"]))
    if how == "bytes":
        (copy / "meta.json").write_bytes(data.draw(st.binary(max_size=40)) + b"\xff\xfe")
    else:
        if how == "whole":
            meta = data.draw(JSON.filter(lambda v: not isinstance(v, dict)))
        elif how == "recording":
            meta["recordings"][0][data.draw(st.sampled_from(["name", "frame_rate_hz", "frame_step"]))] = data.draw(JSON)
        else:
            field = data.draw(st.sampled_from(sorted(meta)))
            meta = {k: v for k, v in meta.items() if k != field} if how == "drop" else {**meta, field: data.draw(JSON)}
        (copy / "meta.json").write_text(json.dumps(meta))
    try:
        cache = TrajectoryCache.open(copy)
    except DedError as error:
        assert str(copy) in str(error) and "\n" not in str(error)
        return
    original = TrajectoryCache.open(cache_folder)
    assert all(np.array_equal(cache.arrays[k], original.arrays[k]) for k in original.arrays)
    assert len(cache.tracks.first) == len(original.tracks.first)  # every field it reads is usable
    assert cache.recording_names == [r["name"] for r in cache.meta["recordings"]]


def test_a_cache_without_its_integrity_record_is_refused(cache_folder, tmp_path, capsys):
    """The manifest removed and a position altered: refused, not converted without a word."""
    import json
    import shutil

    from ded.cli import main

    copy = tmp_path / "cache"
    shutil.copytree(cache_folder, copy)
    meta = json.loads((copy / "meta.json").read_text())
    meta.pop("manifest")
    (copy / "meta.json").write_text(json.dumps(meta))
    positions = np.load(copy / "positions.npy")
    positions[3, 1] += 100.0
    np.save(copy / "positions.npy", positions)
    code = main(["convert", str(copy), "--to", "highd", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "field manifest is missing" in err, err
    assert not (tmp_path / "out").exists()
