"""The bad-input catalogue through the command line: each case exits 2 with a message naming the file,
line or field and what was expected, or is accepted (and, where the data are suspect, says so)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import classic_rows, straight_vehicle
from ded.cli import main


def prepare(path, out, capsys):
    code = main(["prepare", str(path), "--out", str(out)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def traffic(n_vehicles: int = 12, count: int = 200) -> list[str]:
    """A few vehicles long enough for targets in every partition."""
    lines = []
    for vehicle in range(1, n_vehicles + 1):
        lines += straight_vehicle(vehicle, first=3 * vehicle, count=count, speed_ft_s=40.0 + vehicle,
                                  x_ft=6.0 + 12.0 * (vehicle % 3), y0_ft=25.0 * vehicle)
    return lines


def csv_of(lines: list[str], offsets_ms: dict[int, int] | None = None) -> str:
    """The classic rows as a modern csv (Global_Time from the rows unless a row index is given another offset)."""
    out = ["Vehicle_ID,Frame_ID,Global_Time,Local_X,Local_Y,Lane_ID,Location,Extra"]
    for i, line in enumerate(lines):
        f = line.split()
        time = int(f[3]) + (offsets_ms or {}).get(i, 0)
        out.append(f"{f[0]},{f[1]},{time},{f[4]},{f[5]},{f[13]},us-101,whatever")
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("case", ["random bytes", "truncated last line", "wrong column count", "header only"])
def test_broken_files_exit_2_naming_what_is_wrong(tmp_path, capsys, case):
    lines = traffic(2, 40)
    path = tmp_path / "bad.txt"
    if case == "random bytes":
        path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
        expected = "binary"
    elif case == "truncated last line":
        path.write_text("\n".join(lines) + "\n" + lines[-1][: len(lines[-1]) // 3] + "\n")
        expected = f"line {len(lines) + 1}"
    elif case == "wrong column count":
        lines[5] = lines[5] + " 7 8"
        path.write_text("\n".join(lines) + "\n")
        expected = "line 6"
    else:
        path = tmp_path / "bad.csv"
        path.write_text(csv_of(lines).splitlines()[0] + "\n")
        expected = "no data rows"
    code, _, err = prepare(path, tmp_path / "cache", capsys)
    assert code == 2 and "Traceback" not in err
    assert str(path) in err and expected in err, err
    assert not (tmp_path / "cache").exists()


def test_frames_out_of_order_and_extra_columns_are_accepted(tmp_path, capsys):
    lines = traffic()
    shuffled = list(np.random.default_rng(1).permutation(lines))
    (tmp_path / "a.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "b.txt").write_text("\n".join(shuffled) + "\n")
    (tmp_path / "c.csv").write_text(csv_of(lines))  # with an unknown column "Extra"
    metas = []
    for name in ("a.txt", "b.txt", "c.csv"):
        code, out, err = prepare(tmp_path / name, tmp_path / f"cache-{name}", capsys)
        assert code == 0, err
        metas.append(__import__("json").loads((tmp_path / f"cache-{name}" / "meta.json").read_text()))
    assert metas[0]["counts"] == metas[1]["counts"] == metas[2]["counts"]


def test_a_vehicle_that_jumps_100_m_is_reported_and_not_used(tmp_path, capsys):
    lines = traffic()
    fields = lines[100].split()  # vehicle 1, its 101st frame: 100 m (328 ft) further along for one frame
    jumped = int(fields[1])
    fields[5] = f"{float(fields[5]) + 328.084:.3f}"
    lines[100] = " ".join(fields)
    (tmp_path / "jump.txt").write_text("\n".join(lines) + "\n")
    code, out, err = prepare(tmp_path / "jump.txt", tmp_path / "cache", capsys)
    assert code == 0, err
    assert "warning: 2 suspect row(s)" in out and f"vehicle 1 at frame {jumped}" in out
    meta = __import__("json").loads((tmp_path / "cache" / "meta.json").read_text())
    assert meta["counts"]["segment_splits"] == 2  # cut before and after the bad row


def test_a_handful_of_rows_with_a_stray_time_offset_are_counted(tmp_path, capsys):
    lines = traffic()
    (tmp_path / "stray.csv").write_text(csv_of(lines, offsets_ms={i: 3_600_000 for i in range(3)}))
    code, out, err = prepare(tmp_path / "stray.csv", tmp_path / "cache", capsys)
    assert code == 0, err
    assert "warning: 3 row(s) in 1 tiny recording(s) of their own" in out and "Global_Time" in out


def test_one_vehicle_one_agent_and_a_crowd(tmp_path, capsys, write_txt):
    # one vehicle only: prepared; scoring a partition without targets is a clear error
    lone = write_txt(straight_vehicle(7, 0, 120, 40.0), "lone.txt")
    code, _, err = prepare(lone, tmp_path / "lone", capsys)
    assert code == 0, err
    empty = [p for p in ("train", "val", "test")
             if __import__("json").loads((tmp_path / "lone" / "meta.json").read_text())["counts"]["partitions"][p]["targets"] == 0]
    assert empty
    assert main(["evaluate", "--data", str(tmp_path / "lone"), "--model", "cv", "--split", empty[0]]) == 2
    assert f"the {empty[0]} partition has no targets" in capsys.readouterr().err
    # a scene of one agent is predicted by the shipped model (every scene of that file has one agent)
    assert main(["predict", str(lone), "--out", str(tmp_path / "lone.parquet"), "--stride", "20"]) == 0
    import pandas as pd

    rows = pd.read_parquet(tmp_path / "lone.parquet")
    assert len(rows) and np.isfinite(rows[["x", "y"]].to_numpy()).all()
    # a crowd: 2,000 vehicles on the road at once
    crowd = []
    for vehicle in range(1, 2001):
        crowd += classic_rows(vehicle, np.arange(0, 31), 6.0 + 12.0 * (vehicle % 40), 30.0 * (vehicle // 40)
                              + 4.0 * np.arange(31))  # 40 ft/s, 3 s of history at frame 30
    path = write_txt(crowd, "crowd.txt")
    assert main(["predict", str(path), "--out", str(tmp_path / "crowd.parquet"), "--stride", "30"]) == 0
    rows = pd.read_parquet(tmp_path / "crowd.parquet")
    assert rows["vehicle_id"].nunique() == 2000 and np.isfinite(rows[["x", "y"]].to_numpy()).all()
