"""`ded simulate`: classic NGSIM `.txt` recordings from SUMO on a US-101-like section.

SUMO (the optional ``eclipse-sumo`` package, extra ``sim``) runs the scenario of
:mod:`ded.data.sumo_scenario` at 10 steps a second and writes its floating-car data (FCD) as
Parquet; everything after that is vectorised numpy: cut to the section and the recorded window,
split tracks at any gap or jump, number vehicles by entry, NGSIM lanes from positions, smoothed
position noise, leaders and followers per frame and lane, feet, one atomic write per recording.
Recordings run in parallel (one SUMO process per CPU core); same seed, same bytes.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from ded.data.sumo_scenario import (
    V_CLASSES,
    ScenarioConfig,
    load_scenario,
    write_sumo_inputs,
)
from ded.errors import DedError
from ded.io import atomic_path
from ded.units import FEET_TO_METRES, FRAME_DT_S, FRAME_RATE_HZ, FUTURE_FRAMES, HISTORY_FRAMES

__all__ = ["ScenarioConfig", "load_scenario", "scenario_statistics", "simulate", "sumo_binaries"]

log = logging.getLogger(__name__)

NGSIM_COLUMNS = (
    "Vehicle_ID Frame_ID Total_Frames Global_Time Local_X Local_Y Global_X Global_Y v_Length "
    "v_Width v_Class v_Vel v_Acc Lane_ID Preceding Following Space_Headway Time_Headway"
).split()
DECIMALS = {"Local_X": 3, "Local_Y": 3, "Global_X": 3, "Global_Y": 3, "v_Length": 1, "v_Width": 1,
            "v_Vel": 2, "v_Acc": 2, "Space_Headway": 2, "Time_Headway": 2}
NO_HEADWAY_S = 9999.99  # NGSIM's Time_Headway of a stopped vehicle with a leader
JUMP_M = 1.0  # a step that far from the kinematics (a teleport) splits a track
FCD_ATTRIBUTES = "x,y,speed,acceleration,type"


def sumo_binaries() -> tuple[Path, Path, dict[str, str]]:
    """Paths of ``sumo`` and ``netconvert`` and the environment to run them in; DedError if SUMO is missing."""
    env = dict(os.environ)
    candidates: list[Path] = []
    try:
        import sumo  # the eclipse-sumo wheel

        home = Path(sumo.SUMO_HOME)
        env["SUMO_HOME"] = str(home)
        candidates.append(home / "bin")
    except ImportError:
        pass
    found = []
    for tool in ("sumo", "netconvert"):
        path = next((d / tool for d in candidates if (d / tool).is_file()), None)
        if path is None and shutil.which(tool):
            path = Path(shutil.which(tool))  # type: ignore[arg-type]
        if path is None:
            raise DedError(
                f"the simulator needs SUMO, and its '{tool}' program was not found: install the "
                "simulator extra with `pip install 'ded[sim]'` (it brings the eclipse-sumo package), or put "
                "an Eclipse SUMO installation on PATH."
            )
        found.append(path)
    return found[0], found[1], env


def recording_seeds(scenario_seed: int, seed: int, recordings: int) -> list[tuple[int, int]]:
    """(SUMO seed, noise seed) of each recording, all derived from the scenario's and the user's seed."""
    children = np.random.SeedSequence([scenario_seed % 2**64, seed % 2**64]).spawn(recordings)
    states = [child.generate_state(2, dtype=np.uint32) for child in children]
    return [(int(s[0]) % (2**31 - 1), int(s[1])) for s in states]


SIMULATED_NAME = re.compile(r".+-v\d+-seed\d+-rec\d+")  # the stem recording_path gives


def recording_path(out_dir: Path, scenario: ScenarioConfig, seed: int, index: int) -> Path:
    """Where recording ``index`` of a run is written (its stem matches ``SIMULATED_NAME``)."""
    return Path(out_dir) / f"{scenario.name}-v{scenario.version}-seed{seed}-rec{index}.txt"


def is_simulated(recording_name: str) -> bool:
    """Whether a cache recording was written by `ded simulate` (by the name it gives its files)."""
    return SIMULATED_NAME.fullmatch(recording_name) is not None


def simulate(
    out_dir: Path,
    scenario: str = "us101-like",
    recordings: int = 1,
    minutes: float = 15.0,
    seed: int = 0,
    noise: bool | None = None,
) -> list[Path]:
    """Writes out_dir/<scenario>-v<version>-seed<seed>-rec<i>.txt (classic NGSIM) and returns the paths."""
    config = load_scenario(scenario)
    if isinstance(recordings, bool) or int(recordings) != recordings or recordings < 1:
        raise DedError(f"recordings must be a whole number >= 1, got {recordings!r}.")
    try:
        minutes = float(minutes)
    except (TypeError, ValueError):
        raise DedError(f"minutes must be a number > 0, got {minutes!r}.") from None
    if not math.isfinite(minutes) or minutes <= 0:
        raise DedError(f"minutes must be a finite number > 0, got {minutes!r}.")
    if round(minutes * 60 * FRAME_RATE_HZ) < 1:
        raise DedError(f"minutes={minutes!r} is shorter than one 0.1 s frame.")
    binaries = sumo_binaries()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    use_noise = config.noise.enabled if noise is None else bool(noise)
    seeds = recording_seeds(config.seed, seed, int(recordings))
    jobs = [
        (recording_path(out_dir, config, seed, i), sumo_seed, noise_seed,
         config.output.base_time_ms + i * config.output.recording_spacing_ms)
        for i, (sumo_seed, noise_seed) in enumerate(seeds)
    ]
    workers = max(1, min(len(jobs), os.cpu_count() or 1))

    def run(job: tuple[Path, int, int, int]) -> Path:
        path, sumo_seed, noise_seed, base_ms = job
        return _simulate_recording(config, binaries, path, minutes, sumo_seed, noise_seed if use_noise else None,
                                   base_ms)

    if workers == 1:
        return [run(job) for job in jobs]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(run, jobs))


def _simulate_recording(
    config: ScenarioConfig, binaries: tuple[Path, Path, dict[str, str]], path: Path, minutes: float,
    sumo_seed: int, noise_seed: int | None, base_time_ms: int,
) -> Path:
    sumo, netconvert, env = binaries
    sim = config.simulation
    n_frames = int(round(minutes * 60 * FRAME_RATE_HZ))
    warmup_frames = int(round(sim.warmup_s * FRAME_RATE_HZ))
    end_s = (warmup_frames + n_frames) * FRAME_DT_S
    with tempfile.TemporaryDirectory(prefix="ded-sumo-") as tmp:
        folder = Path(tmp)
        files = write_sumo_inputs(config, folder, end_s)
        _run([str(netconvert), "--node-files", str(files["nodes"]), "--edge-files", str(files["edges"]),
              "--connection-files", str(files["connections"]), "--output-file", str(files["net"]),
              "--no-turnarounds", "true", "--offset.disable-normalization", "true", "--no-warnings", "true",
              "--rectangular-lane-cut", "true"],  # internal lanes as long as they look: no position jumps
             env, folder, "netconvert")
        fcd = folder / "fcd.parquet"
        _run([str(sumo), "--net-file", str(files["net"]), "--route-files", str(files["routes"]),
              "--additional-files", str(files["additional"]),
              "--begin", "0", "--end", f"{end_s:.1f}", "--step-length", f"{sim.step_length_s:g}",
              "--step-method.ballistic", "true", "--lateral-resolution", f"{config.lane_change.lateral_resolution_m:g}",
              "--seed", str(sumo_seed), "--time-to-teleport", f"{sim.teleport_after_s:g}",
              "--collision.mingap-factor", "0", "--fcd-output", str(fcd), "--fcd-output.geo", "false",
              "--fcd-output.attributes", FCD_ATTRIBUTES, "--device.fcd.begin", f"{warmup_frames * FRAME_DT_S:.1f}",
              "--fcd-output.filter-edges.input-file", str(files["fcd_edges"]),
              "--statistic-output", str(folder / "statistics.xml"),
              "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true"],
             env, folder, "sumo")
        _log_sumo_statistics(folder / "statistics.xml", path.name)
        columns = fcd_to_ngsim(pd.read_parquet(fcd), config, warmup_frames, n_frames, noise_seed, base_time_ms)
    with atomic_path(path) as temporary:
        write_classic_txt(temporary, columns)
    return path


def _log_sumo_statistics(statistics: Path, name: str) -> None:
    try:
        root = ET.parse(statistics).getroot()
    except (OSError, ET.ParseError):
        return
    teleports, safety = root.find("teleports"), root.find("safety")
    log.info("%s: SUMO teleports %s, collisions %s, emergency braking %s", name,
             None if teleports is None else teleports.get("total"),
             None if safety is None else safety.get("collisions"),
             None if safety is None else safety.get("emergencyBraking"))


def _run(command: list[str], env: dict[str, str], cwd: Path, name: str) -> None:
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    if result.returncode != 0:
        tail = " ".join((result.stderr or result.stdout).split())[-600:]
        raise DedError(f"{name} failed (exit status {result.returncode}) on this scenario: {tail}")


# ---------------------------------------------------------------------------------------------
# FCD -> NGSIM
# ---------------------------------------------------------------------------------------------


def fcd_to_ngsim(
    fcd: pd.DataFrame, config: ScenarioConfig, warmup_frames: int, n_frames: int,
    noise_seed: int | None, base_time_ms: int,
) -> dict[str, np.ndarray]:
    """NGSIM classic columns (feet) from SUMO FCD rows (metres), vectorised; rows sorted by vehicle, frame."""
    net, out = config.network, config.output
    step = np.rint(fcd["timestep_time"].to_numpy() * FRAME_RATE_HZ).astype(np.int64) - warmup_frames
    x = fcd["vehicle_x"].to_numpy(np.float64)
    y = fcd["vehicle_y"].to_numpy(np.float64)
    keep = (step >= 0) & (step < n_frames) & (x >= 0.0) & (x <= net.section_length_m)
    sumo_id = pd.factorize(fcd["vehicle_id"].to_numpy()[keep])[0]
    type_code, type_names = pd.factorize(fcd["vehicle_type"].to_numpy()[keep])
    step, x, y = step[keep], x[keep], y[keep]
    speed = fcd["vehicle_speed"].to_numpy(np.float64)[keep]
    accel = fcd["vehicle_acceleration"].to_numpy(np.float64)[keep]
    order = np.lexsort((step, sumo_id))
    sumo_id, type_code, step, x, y, speed, accel = (a[order] for a in (sumo_id, type_code, step, x, y, speed, accel))
    n = len(step)
    if n == 0:
        raise DedError(f"scenario {config.name!r}: no vehicle entered the section in the recorded window.")

    # Tracks: a new one at every new SUMO vehicle, frame gap, or kinematic jump (a teleport).
    new = np.ones(n, dtype=bool)
    expected_dx = 0.5 * (speed[1:] + speed[:-1]) * FRAME_DT_S
    jump = (np.abs(np.diff(x) - expected_dx) > JUMP_M) | (np.abs(np.diff(y)) > JUMP_M)
    new[1:] = (sumo_id[1:] != sumo_id[:-1]) | (step[1:] != step[:-1] + 1) | jump
    splits = int(((sumo_id[1:] == sumo_id[:-1]) & new[1:]).sum())
    if splits:
        log.info("%s: %d track(s) split at a gap or jump", config.name, splits)
    track = np.cumsum(new) - 1
    start = np.flatnonzero(new)
    length = np.diff(np.append(start, n))
    # Vehicle_ID by entry: first frame, then the one further downstream first, then the left one.
    entry_order = np.lexsort((-y[start], -x[start], step[start]))
    vehicle_of_track = np.empty(len(start), dtype=np.int64)
    vehicle_of_track[entry_order] = np.arange(1, len(start) + 1)
    vehicle = vehicle_of_track[track]
    by_vehicle = np.argsort(vehicle, kind="stable")  # tracks are contiguous blocks already in frame order
    vehicle, track, type_code, step, x, y, speed, accel = (
        a[by_vehicle] for a in (vehicle, track, type_code, step, x, y, speed, accel))
    total_frames = length[track]

    # NGSIM lanes from the true lateral position: 1 = median lane .. main_lanes, then aux, on-, off-ramp.
    lateral_m = -y
    lanes, width = net.main_lanes, net.lane_width_m
    on_main = lateral_m < lanes * width
    outside = np.where(x < net.merge_m, lanes + 2, np.where(x < net.diverge_m, lanes + 1, lanes + 3))
    lane = np.where(on_main, np.clip(np.floor(lateral_m / width).astype(np.int64) + 1, 1, lanes), outside)

    local_x_m, local_y_m = lateral_m.copy(), x.copy()
    if noise_seed is not None:
        rng = np.random.default_rng(noise_seed)
        order_start = np.flatnonzero(np.r_[True, vehicle[1:] != vehicle[:-1]])
        sigma_frames = config.noise.correlation_s * FRAME_RATE_HZ
        local_y_m += config.noise.longitudinal_m * smoothed_noise(rng, order_start, n, sigma_frames)
        local_x_m += config.noise.lateral_m * smoothed_noise(rng, order_start, n, sigma_frames)

    ft = 1.0 / FEET_TO_METRES
    local_x, local_y = local_x_m * ft, local_y_m * ft
    heading = math.radians(out.heading_deg)
    ux, uy = math.cos(heading), math.sin(heading)  # travel direction; Local_X grows to its right
    global_x = out.global_origin_ft[0] + local_y * ux + local_x * uy
    global_y = out.global_origin_ft[1] + local_y * uy - local_x * ux

    types = {t.id: t for t in config.vehicle_types}
    known = [types[str(name)] for name in type_names]
    v_length = np.array([t.length_m for t in known])[type_code] * ft
    v_width = np.array([t.width_m for t in known])[type_code] * ft
    v_class = np.array([V_CLASSES[t.v_class][1] for t in known], dtype=np.int64)[type_code]
    v_vel, v_acc = speed * ft, accel * ft

    # Leader and follower in the same lane at the same frame, by position along the road.
    preceding = np.zeros(n, dtype=np.int64)
    following = np.zeros(n, dtype=np.int64)
    space_headway = np.zeros(n)
    in_lane = np.lexsort((local_y, lane, step))
    pair = (step[in_lane][1:] == step[in_lane][:-1]) & (lane[in_lane][1:] == lane[in_lane][:-1])
    behind, ahead = in_lane[:-1][pair], in_lane[1:][pair]
    preceding[behind] = vehicle[ahead]
    following[ahead] = vehicle[behind]
    space_headway[behind] = local_y[ahead] - local_y[behind]
    moving = np.round(v_vel, DECIMALS["v_Vel"]) > 0  # as written: a stopped vehicle reads v_Vel 0.00
    time_headway = np.where(preceding == 0, 0.0,
                            np.where(moving, space_headway / np.where(moving, v_vel, 1.0), NO_HEADWAY_S))
    time_headway = np.minimum(time_headway, NO_HEADWAY_S)

    frame = step + out.first_frame
    return {
        "Vehicle_ID": vehicle, "Frame_ID": frame, "Total_Frames": total_frames,
        "Global_Time": base_time_ms + 100 * frame, "Local_X": local_x, "Local_Y": local_y,
        "Global_X": global_x, "Global_Y": global_y, "v_Length": v_length, "v_Width": v_width,
        "v_Class": v_class, "v_Vel": v_vel, "v_Acc": v_acc, "Lane_ID": lane, "Preceding": preceding,
        "Following": following, "Space_Headway": space_headway, "Time_Headway": time_headway,
    }


def smoothed_noise(rng: np.random.Generator, starts: np.ndarray, n: int, sigma_frames: float) -> np.ndarray:
    """Unit-variance Gaussian-smoothed white noise, independent per block of rows beginning at ``starts``."""
    radius = max(1, int(4.0 * sigma_frames + 0.5))
    taps = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (taps / sigma_frames) ** 2)
    kernel /= np.sqrt(np.sum(kernel**2))
    lengths = np.diff(np.append(starts, n))
    block = np.repeat(np.arange(len(starts)), lengths)
    # Each block gets `radius` samples of its own white noise on each side, so blocks never mix.
    padded_start = np.cumsum(np.r_[0, lengths[:-1] + 2 * radius])
    white = rng.standard_normal(int(lengths.sum() + 2 * radius * len(starts)))
    smooth = np.convolve(white, kernel, mode="same")
    return smooth[padded_start[block] + radius + (np.arange(n) - starts[block])]


def write_classic_txt(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Write the 18 NGSIM columns as space-separated text without a header (pyarrow's C++ writer)."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    arrays = []
    for name in NGSIM_COLUMNS:
        values = columns[name]
        if name in DECIMALS:
            values = np.round(values.astype(np.float64), DECIMALS[name]) + 0.0  # + 0.0: no "-0"
        else:
            values = values.astype(np.int64)
        arrays.append(pa.array(values))
    table = pa.Table.from_arrays(arrays, names=NGSIM_COLUMNS)
    options = pa_csv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    pa_csv.write_csv(table, str(path), write_options=options)


# ---------------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------------


def scenario_statistics(path: Path) -> dict:
    """Speed stats, share below 15 m/s, lane changes per vehicle-km, CV RMSE, rows and vehicles of a classic .txt."""
    table = pd.read_csv(path, sep=r"\s+", header=None, usecols=[0, 1, 4, 5, 11, 13],
                        names=["vid", "frame", "lx", "ly", "vel", "lane"])
    table = table.sort_values(["vid", "frame"], kind="stable")
    vid, frame = table["vid"].to_numpy(), table["frame"].to_numpy()
    x_m, y_m = table["lx"].to_numpy() * FEET_TO_METRES, table["ly"].to_numpy() * FEET_TO_METRES
    speed = table["vel"].to_numpy() * FEET_TO_METRES
    lane = table["lane"].to_numpy()
    same = (vid[1:] == vid[:-1]) & (frame[1:] == frame[:-1] + 1)
    lane_changes = int((same & (lane[1:] != lane[:-1])).sum())
    vehicle_km = float(np.abs(np.diff(y_m))[same].sum() / 1000.0)
    percentiles = np.percentile(speed, [5, 25, 50, 75, 95]) if len(speed) else np.full(5, np.nan)
    rmse, targets = cv_rmse(vid, frame, x_m, y_m)
    n_frames = len(np.unique(frame))
    return {
        "file": str(path), "rows": int(len(table)), "vehicles": int(len(np.unique(vid))), "frames": n_frames,
        "vehicles_per_frame": float(len(table) / max(n_frames, 1)),
        "speed_mean_mps": float(speed.mean()), "speed_std_mps": float(speed.std()),
        "speed_percentiles_mps": {p: float(v) for p, v in zip(("p5", "p25", "p50", "p75", "p95"), percentiles, strict=True)},
        "share_below_15_mps": float((speed < 15.0).mean()),
        "lane_changes": lane_changes, "vehicle_km": vehicle_km,
        "lane_changes_per_vehicle_km": float(lane_changes / vehicle_km) if vehicle_km > 0 else float("nan"),
        "cv_rmse_m": rmse, "cv_targets": targets,
    }


def cv_rmse(vid: np.ndarray, frame: np.ndarray, x_m: np.ndarray, y_m: np.ndarray) -> tuple[list[float], int]:
    """Constant-velocity RMSE at 1..5 s (PROTOCOL section 4 check), rows sorted by vehicle then frame."""
    n = len(frame)
    index = np.arange(n)

    def present(offset: int) -> np.ndarray:
        j = np.clip(index + offset, 0, max(n - 1, 0))
        return (index + offset >= 0) & (index + offset < n) & (vid[j] == vid) & (frame[j] == frame + offset)

    # Frames are contiguous within a vehicle's rows when f-30 and f+50 are both where expected.
    anchors = index[present(-HISTORY_FRAMES) & present(FUTURE_FRAMES)]
    result = []
    for seconds in range(1, 6):
        h = seconds * FRAME_RATE_HZ
        scale = h / 2.0  # the velocity is (p(f) - p(f-2)) / 0.2 s
        ex = x_m[anchors] + scale * (x_m[anchors] - x_m[anchors - 2]) - x_m[anchors + h]
        ey = y_m[anchors] + scale * (y_m[anchors] - y_m[anchors - 2]) - y_m[anchors + h]
        result.append(float(np.sqrt(np.mean(ex**2 + ey**2))) if len(anchors) else float("nan"))
    return result, int(len(anchors))
