"""The default path, end to end: the shipped DED at its stored sampler, per scene and per frame, one CPU thread.

Usage:
  python benchmarks/e2e_latency.py [--agents 50 100 150 300] [--repeats 20] [--samplers stored 8,3]
      [--presets ded ded-ahead] [--checkpoints CKPT ...] [--out benchmarks/out/e2e-latency.json] [--quick]
  python benchmarks/e2e_latency.py --pair FIRST SECOND [--agents 150] [--repeats 60]
      [--out benchmarks/out/e2e-latency-paired.json]

The scenes: for each N, a synthetic recording of N vehicles that are all on the road for the whole
recording (``crowded_recording``: 5 lanes 3.7 m apart, about 30 m between vehicles of a lane, speeds
10-30 m/s, faster to the left, oscillating; a tenth change lane), written to a temporary folder in
the classic 18-column NGSIM layout (feet) and read with ``read_ngsim`` like a real file, so every
scene and every frame holds exactly N agents. The model: the shipped one (``ded/weights``) at the
sampler stored in it (M = 16, S = 5, what ``ded predict``, ``ded replay`` and ``Predictor`` run when
given no ``--samples`` / ``--steps``), and at each further ``--samplers M,S`` as another row. With
``--presets NAME ...`` (``--samplers none`` drops the shipped rows), also each registry entry at its CPU
preset with freshly initialised weights (the road-ahead issue's cost check: ``ded-ahead`` against
``ded``, the same sizes and sampler, the road context the only difference; a fresh model costs what
a trained one does). With ``--checkpoints CKPT ...``, also each of those checkpoints at its own stored
sampler (both shipped models measured side by side, at one load: ``ded standing``'s cost column).
``torch.set_num_threads(1)`` throughout. Timed, per N and sampler:

- ``predict``: ``ded predict``'s work per scene (``ded.evaluation.predict.predict_cache``'s loop), from
  the prepared cache: the loader builds the scene (``SceneDataset`` + ``collate_scenes``), the model
  predicts every agent with a full history (keyed noise, as ``ded predict``), and
  ``PredictionWriter.write`` turns it into export rows. One scene a batch (a scene's latency), after
  ``--warmup`` scenes. Not included: reading the file (done once, outside), the cache build from the
  loaded recording (``prepare`` less its read phase, and ``TrajectoryCache.open``: once per file,
  reported per file as ``cache_build_ms``) and writing the rows to disk (``PredictionWriter.close``,
  reported per scene as ``file_write_ms``).
- ``predict_batch16``: the same at ``ded predict``'s default ``--batch-size 16``: a batch's time
  divided by its 16 scenes (throughput per scene, not a scene's latency).
- ``streaming``: ``Predictor.update(frame) + predict()`` per frame through ``replay_recording`` (what
  ``ded replay`` runs), every agent predicted every frame, after the first ``31 + --warmup`` frames
  (the 3 s that fill every history, and warm-up).
- ``model_only``: ``measure_latency``'s forward pass on a prebuilt batch (the first scene of the same
  recording; no scene building, no conversion), the figure of ``benchmarks/ded_cost.py``.

With ``--pair FIRST SECOND`` (each a registry name at its CPU preset with fresh weights, or a checkpoint
path; a checkpoint path ending in ``@resolved`` is loaded with ``resolve_overlaps=True``, one ending in
``@resolved-all``, with every scene sample resolved, ``resolve_modes="all"``), only the two
are measured, interleaved: scene by scene, each scene's ``predict`` work (as above, batch size 1; the
scene is built once by the loader and its time counted for both, as each would build it) is timed for
both, in the order FIRST, SECOND on even scenes and SECOND, FIRST on odd ones, each model's
``model_only`` pass on the prebuilt scene right after its own predict, so that a change of the
machine's load falls on both alike. ``--agents`` defaults to 150 here. Reported per path: each one's median and p90, the median over scenes of SECOND's time divided
by FIRST's on the same scene, with a 95 % interval from 2,000 bootstrap resamples of the scenes, and
the ratio of the two medians (the cost goal of issue 33 is read off this, one run).

Each figure: median and p90 over ``--repeats`` scenes, batches (a quarter as many, at least 3) or
frames, in ms. The machine's load average (``os.getloadavg``) is recorded at the start and end and
before each N: the figures are only as quiet as the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ded.data.cache import TrajectoryCache, prepare
from ded.data.classic_txt import NGSIM_COLUMNS, write_classic_txt
from ded.data.readers import BENCHMARK_LOCATIONS, Recording, read_ngsim
from ded.data.scenes import SceneDataset, collate_scenes, scene_loader
from ded.deploy.streaming import Predictor, replay_recording
from ded.evaluation.complexity import measure_latency
from ded.evaluation.export import PredictionWriter
from ded.evaluation.flops import seeded_inference
from ded.io import write_result_json
from ded.models.base import TrajectoryModel
from ded.models.checkpoint import load_model
from ded.models.diffusion import SamplerChange
from ded.models.shipped import shipped_checkpoint
from ded.provenance import provenance
from ded.timing import summary_ms
from ded.units import FEET_TO_METRES, HISTORY_FRAMES

PATHS = ("predict", "predict_batch16", "streaming", "model_only")
LABELS = {"predict": "`ded predict` per scene", "predict_batch16": "`ded predict` --batch-size 16, per scene",
          "streaming": "streaming update + predict per frame", "model_only": "model only (prebuilt batch)"}
DEFAULT_BATCH_SIZE = 16  # ded predict's --batch-size default
SEED = 0


@dataclass(frozen=True)
class Sampler:
    """The ED sampler a row runs at: the checkpoint's stored one (both None) or M samples, S DDIM steps."""

    samples: int | None = None
    steps: int | None = None

    @property
    def change(self) -> SamplerChange | None:
        """The typed change ``load_model`` takes (as ``--samples`` / ``--steps`` give it); None: the stored one."""
        if self.samples is None:
            return None
        return SamplerChange(num_samples=self.samples, sample_steps=self.steps)


def sampler_argument(text: str) -> Sampler | None:
    """``stored``, ``M,S`` or ``none`` (no shipped-model row; argparse type)."""
    if text == "none":
        return None
    if text == "stored":
        return Sampler()
    try:
        samples, steps = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'stored' or M,S (e.g. 8,3), got {text!r}") from None
    if samples < 1 or steps < 1:
        raise argparse.ArgumentTypeError(f"M and S must be positive, got {text!r}")
    return Sampler(samples, steps)


# ----------------------------------------------------------------------------- the scenes
def crowded_recording(path: Path, agents: int, frames: int, seed: int = 0, lanes: int = 5) -> int:
    """A classic NGSIM ``.txt`` (feet) of ``agents`` vehicles all present in every one of ``frames``
    10 Hz frames (module docstring); returns the rows written."""
    rng = np.random.default_rng(seed)
    lane = np.arange(agents) % lanes  # round robin: the lanes fill evenly
    rng.shuffle(lane)
    y0 = np.zeros(agents)  # m along the road at frame 1
    for index in range(lanes):
        members = np.flatnonzero(lane == index)
        if len(members):
            y0[members] = np.cumsum(rng.uniform(0.5, 1.5, size=len(members)) * 30.0)
    speed = 10.0 + 20.0 * (0.3 + 0.4 * lane / max(lanes - 1, 1)) + rng.normal(0.0, 1.0, agents)  # m/s
    t = np.arange(frames) * 0.1  # (F,) s
    period, phase = rng.uniform(6.0, 14.0, agents), rng.uniform(0.0, 2 * np.pi, agents)
    # m: the speed oscillates by +-1.5 m/s around the vehicle's mean (the integral of its sine)
    y = y0[:, None] + speed[:, None] * t + 1.5 * period[:, None] / (2 * np.pi) * (
        np.cos(phase[:, None]) - np.cos(2 * np.pi * t / period[:, None] + phase[:, None]))  # (N, F)
    x = np.repeat(((lane + 0.5) * 3.7)[:, None], frames, axis=1)  # (N, F) m
    changing = (rng.random(agents) < 0.1) & (lanes > 1)
    side = np.where(lane == lanes - 1, -1.0, 1.0)
    ramp = np.clip((t[None, :] - rng.uniform(0.0, max(t[-1] - 4.0, 0.0), agents)[:, None]) / 4.0, 0.0, 1.0)
    x = x + np.where(changing, side, 0.0)[:, None] * 3.7 * (3 * ramp**2 - 2 * ramp**3)
    lane_id = lane[:, None] + 1 + np.where(changing[:, None] & (ramp > 0.5), side[:, None], 0).astype(np.int64)
    vehicle = np.repeat(np.arange(1, agents + 1), frames)  # rows by (vehicle, frame), as NGSIM's
    frame = np.tile(np.arange(1, frames + 1), agents)
    columns = {"Vehicle_ID": vehicle, "Frame_ID": frame, "Total_Frames": np.full(len(vehicle), frames),
               "Global_Time": 1_000_000_000_000 + 100 * frame, "Local_X": x.ravel() / FEET_TO_METRES,
               "Local_Y": y.ravel() / FEET_TO_METRES, "v_Vel": np.repeat(speed / FEET_TO_METRES, frames),
               "Lane_ID": lane_id.ravel(), "v_Length": np.full(len(vehicle), 15.0), "v_Width": np.full(len(vehicle), 6.0),
               "v_Class": np.full(len(vehicle), 2)}
    for name in NGSIM_COLUMNS:
        columns.setdefault(name, np.zeros(len(vehicle)))
    write_classic_txt(path, columns)
    return len(vehicle)


def frames_needed(warmup: int, repeats: int) -> int:
    """Frames of a recording enough for every path: 31 to fill a history, then the scenes timed."""
    batches = max(3, repeats // 4)
    return HISTORY_FRAMES + 1 + max(warmup + repeats, DEFAULT_BATCH_SIZE * (1 + batches)) + 1


# ----------------------------------------------------------------------------- the timings
def summary(times_ms: list[float]) -> dict:
    """Median, p90, min and max of ``times_ms`` and their count (``ded.timing.summary_ms``'s formula)."""
    figures = summary_ms(times_ms)
    return {key: figures[key] for key in ("median_ms", "p90_ms", "min_ms", "max_ms", "n")}


def time_predict(model: TrajectoryModel, cache: TrajectoryCache, work: Path, batch_size: int, warmup: int,
                 repeats: int) -> tuple[dict, dict]:
    """``ded predict``'s loop per batch (module docstring): per-scene ms of scene building + prediction +
    export rows, and per-scene ms of writing those rows to a file."""
    dataset = SceneDataset(cache, partition="all", stride=1, require_future=False)
    batches = iter(scene_loader(dataset, batch_size=batch_size))
    per_scene, write = [], []
    for index in range(warmup + repeats):
        writer = PredictionWriter(work / "predictions.parquet", cache.recording_names)
        began = time.perf_counter()
        batch = next(batches)
        full_history = batch.agent_valid & batch.history_valid.all(dim=-1)  # (B, N)
        prediction = model.predict(batch, full_history, noise_seed=SEED)
        writer.write(batch, prediction, full_history)
        built = time.perf_counter()
        writer.close()
        closed = time.perf_counter()
        if index >= warmup:
            per_scene.append(1000.0 * (built - began) / batch.num_scenes)
            write.append(1000.0 * (closed - built) / batch.num_scenes)
    return summary(per_scene), summary(write)


def time_streaming(model: TrajectoryModel, recording: Recording, warmup: int, repeats: int) -> dict:
    """``Predictor.update + predict`` per frame (``replay_recording``), after 31 + ``warmup`` frames."""
    predictor = Predictor(model, units="m", seed=SEED)
    first = int(recording.frame.min())
    filled = HISTORY_FRAMES + 1 + warmup
    replay_recording(predictor, recording, start=first, seconds=filled / 10)
    timed = replay_recording(predictor, recording, start=first + filled, seconds=repeats / 10)
    latency = timed["latency_ms"]
    return {"median_ms": latency["median"], "p90_ms": latency["p90"], "max_ms": latency["max"],
            "n": timed["predicted_frames"], "agents_per_frame": timed["agents_per_frame_median"]}


def build_cache(recording_file: Path, out: Path) -> tuple[TrajectoryCache, dict]:
    """``ded predict``'s cache of one file, and its build's ms from the loaded recording (``prepare``
    less its read phase, plus ``TrajectoryCache.open``)."""
    began = time.perf_counter()
    meta = prepare([recording_file], out, locations=BENCHMARK_LOCATIONS)
    prepared = time.perf_counter()
    cache = TrajectoryCache.open(out)
    opened = time.perf_counter()
    read_ms = 1000.0 * meta["phase_seconds"]["read"]
    return cache, {"read_ms_excluded": round(read_ms, 2),
                   "cache_build_ms": round(1000.0 * (prepared - began) - read_ms + 1000.0 * (opened - prepared), 2)}


def measure_agents(models: dict[str, TrajectoryModel], agents: int, warmup: int, repeats: int, work: Path) -> list[dict]:
    """Every path's timing for scenes of ``agents`` agents, one row per sampler."""
    frames = frames_needed(warmup, repeats)
    path = work / f"crowded-{agents}.txt"
    rows_written = crowded_recording(path, agents, frames, seed=SEED)
    (recording,) = read_ngsim(path)  # reading: outside every timing
    cache, build = build_cache(path, work / f"cache-{agents}")
    scene = collate_scenes([SceneDataset(cache, "all", stride=1, require_future=False)[0]])
    load = os.getloadavg()
    rows = []
    for label, model in models.items():
        predict, file_write = time_predict(model, cache, work, 1, warmup, repeats)
        predict16, _ = time_predict(model, cache, work, DEFAULT_BATCH_SIZE, 1, max(3, repeats // 4))
        streaming = time_streaming(model, recording, warmup, repeats)
        model_only = measure_latency(model, scene, threads=1, repeats=repeats, warmup=warmup, seed=SEED)
        rows.append({
            "agents": agents, "sampler": label, "sampler_settings": model.sampler_description(),
            "agents_per_scene": int(scene.agent_valid.sum()), "recording_frames": frames, "recording_rows": rows_written,
            "load_average_before": [round(v, 2) for v in load],
            "paths_ms": {"predict": predict, "predict_batch16": predict16, "streaming": streaming,
                         "model_only": {k: model_only[k] for k in ("median_ms", "p90_ms", "min_ms")}
                         | {"n": model_only["repeats"]}},
            "file_write_ms_per_scene": file_write, **build,
        })
        print(format_row(rows[-1]), flush=True)
    return rows


# ----------------------------------------------------------------------------- two models interleaved
RESOLVED_SUFFIX = "@resolved"
RESOLVED_ALL_SUFFIX = "@resolved-all"
BOOTSTRAP = 2000


def pair_model(spec: str) -> tuple[str, TrajectoryModel]:
    """A ``--pair`` item: a registry name (its CPU preset, fresh weights) or a checkpoint path, which with
    ``@resolved`` is loaded with its scene's most likely futures' overlaps resolved (``@resolved-all``:
    every scene sample's); returns a label and the model."""
    suffix = next((s for s in (RESOLVED_ALL_SUFFIX, RESOLVED_SUFFIX) if spec.endswith(s)), None)
    path = Path(spec[: -len(suffix)] if suffix else spec)
    if path.suffix == ".pt":
        if suffix is None:
            model, _ = load_model(path)
            return path.name, model.eval()
        modes = "all" if suffix == RESOLVED_ALL_SUFFIX else "most-likely"
        model, _ = load_model(path, resolve_overlaps=True, resolve_modes=modes)
        return f"{path.name} (overlaps resolved{', every sample' if modes == 'all' else ''})", model.eval()
    if suffix:
        raise SystemExit(f"--pair {spec}: {suffix} needs a checkpoint path (.pt)")
    return f"{spec} preset, fresh weights", preset_model(spec)


def ratio_figures(first_ms: list[float], second_ms: list[float], seed: int = SEED) -> dict:
    """SECOND's time over FIRST's on the same scenes: the median ratio with its bootstrap 95 % interval
    over the scenes, and the ratio of the two medians."""
    first, second = np.asarray(first_ms), np.asarray(second_ms)
    ratios = second / first
    rng = np.random.default_rng(seed)
    draws = np.median(ratios[rng.integers(0, len(ratios), size=(BOOTSTRAP, len(ratios)))], axis=1)
    low, high = np.quantile(draws, [0.025, 0.975])
    return {"median_ratio": round(float(np.median(ratios)), 3), "ci95": [round(float(low), 3), round(float(high), 3)],
            "ratio_of_medians": round(float(np.median(second) / np.median(first)), 3), "n": int(len(ratios))}


def time_pair(first: TrajectoryModel, second: TrajectoryModel, cache: TrajectoryCache, scene, work: Path,
              warmup: int, repeats: int) -> dict:
    """The ``predict`` and ``model_only`` paths of both models interleaved scene by scene (module docstring)."""
    dataset = SceneDataset(cache, partition="all", stride=1, require_future=False)
    models = (first, second)
    predict: tuple[list[float], list[float]] = ([], [])
    model_only: tuple[list[float], list[float]] = ([], [])
    batches = iter(scene_loader(dataset, batch_size=1))
    for index in range(warmup + repeats):
        began = time.perf_counter()
        batch = next(batches)  # the scene, built once: its time goes to both, as each would build it
        built = 1000.0 * (time.perf_counter() - began)
        full_history = batch.agent_valid & batch.history_valid.all(dim=-1)
        for which in ((0, 1) if index % 2 == 0 else (1, 0)):
            writer = PredictionWriter(work / f"paired-{which}.parquet", cache.recording_names)
            began = time.perf_counter()
            prediction = models[which].predict(batch, full_history, noise_seed=SEED)
            writer.write(batch, prediction, full_history)
            elapsed = built + 1000.0 * (time.perf_counter() - began)
            writer.close()
            began = time.perf_counter()
            models[which](scene)
            alone = 1000.0 * (time.perf_counter() - began)
            if index >= warmup:
                predict[which].append(elapsed)
                model_only[which].append(alone)
    return {path: {"first": summary(times[0]), "second": summary(times[1]), "second_over_first": ratio_figures(*times)}
            for path, times in (("predict", predict), ("model_only", model_only))}


def run_pair(specs: tuple[str, str], agents: list[int], repeats: int, warmup: int) -> dict:
    """``--pair``: the two models interleaved at each ``agents`` count; a JSON-ready result."""
    torch.set_num_threads(1)
    load_start = os.getloadavg()
    began = time.perf_counter()
    (first_label, first), (second_label, second) = (pair_model(spec) for spec in specs)
    rows = []
    with tempfile.TemporaryDirectory(prefix="ded-e2e-pair-") as work:
        for n in agents:
            path = Path(work) / f"crowded-{n}.txt"
            crowded_recording(path, n, HISTORY_FRAMES + 1 + warmup + repeats + 1, seed=SEED)
            cache, _ = build_cache(path, Path(work) / f"cache-{n}")
            scene = collate_scenes([SceneDataset(cache, "all", stride=1, require_future=False)[0]])
            with contextlib.ExitStack() as stack:  # both in eval and inference mode, the RNG restored after
                for model in (first, second):
                    stack.enter_context(seeded_inference(model, SEED))
                figures = time_pair(first, second, cache, scene, Path(work), warmup, repeats)
            rows.append({"agents": n, "agents_per_scene": int(scene.agent_valid.sum()),
                         "load_average_before": [round(v, 2) for v in os.getloadavg()], "paths_ms": figures})
            for key in ("predict", "model_only"):
                f = figures[key]
                r = f["second_over_first"]
                print(f"{n} agents, {key}: {first_label} {f['first']['median_ms']:.1f} ms, {second_label} "
                      f"{f['second']['median_ms']:.1f} ms; second / first {r['median_ratio']:.2f} "
                      f"[{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}] (ratio of medians {r['ratio_of_medians']:.2f})", flush=True)
    return {"pair": {"first": first_label, "second": second_label, "specs": list(specs)},
            "threads": torch.get_num_threads(), "torch": torch.__version__, "repeats": repeats, "warmup": warmup,
            "cpu_count": os.cpu_count(), "load_average_start": [round(v, 2) for v in load_start],
            "load_average_end": [round(v, 2) for v in os.getloadavg()], "seconds": round(time.perf_counter() - began, 1),
            "order": "scene by scene: first then second on even scenes, second then first on odd ones",
            "paths": {"predict": "ded predict's work per scene at batch size 1: the loader's scene (built once, its "
                                 "time counted for both), model.predict with keyed noise, PredictionWriter.write's "
                                 "export rows",
                      "model_only": "model(batch) on the prebuilt first scene, right after the model's own predict"},
            "rows": rows, **provenance()}


# ----------------------------------------------------------------------------- the report
def format_row(row: dict) -> str:
    """One markdown table row: median (p90) ms of each path."""
    cells = [f"{row['paths_ms'][p]['median_ms']:.1f} ({row['paths_ms'][p]['p90_ms']:.1f})" for p in PATHS]
    return f"| {row['agents']} | {row['sampler']} | " + " | ".join(cells) + " |"


def table_header() -> str:
    """The markdown table's header (median (p90) ms)."""
    return ("| agents | sampler | " + " | ".join(LABELS[p] for p in PATHS) + " |\n"
            + "| ---: | --- | " + " | ".join("---:" for _ in PATHS) + " |")


def sampler_label(model: TrajectoryModel, sampler: Sampler) -> str:
    settings = model.sampler_description()
    name = f"M = {settings['M']}, S = {settings['S']}"
    return f"{name} (stored, the default)" if sampler.samples is None else name


def preset_model(name: str) -> TrajectoryModel:
    """The registry entry ``name`` at its CPU preset, weights freshly initialised (seeded)."""
    from ded.config import load_config, load_preset
    from ded.models.registry import architecture, build

    arch = architecture(name)
    block = load_preset(arch.preset)["model"]
    torch.manual_seed(SEED)
    return build(name, load_config(arch.config, block)).eval()


def run(agents: list[int], repeats: int, warmup: int, samplers: list[Sampler | None],
        presets: tuple[str, ...] = (), checkpoints: tuple[Path, ...] = ()) -> dict:
    """Every path for every ``agents`` count and sampler (module docstring); a JSON-ready result."""
    torch.set_num_threads(1)
    load_start = os.getloadavg()
    began = time.perf_counter()
    models = {}
    for sampler in samplers:
        if sampler is None:
            continue
        model, _ = load_model(shipped_checkpoint(), sampler.change)
        models[sampler_label(model, sampler)] = model.eval()
    for path in checkpoints:  # other checkpoints at their own stored samplers, measured beside the rest
        model, _ = load_model(path)
        settings = model.sampler_description() or {}
        models[f"{path.name}, stored" + (f" (M = {settings['M']}, S = {settings['S']})" if settings else "")] = \
            model.eval()
    for name in presets:
        model = preset_model(name)
        settings = model.sampler_description() or {}
        models[f"{name} preset, fresh weights" + (f" (M = {settings['M']}, S = {settings['S']})" if settings else "")] = model
    print(table_header(), flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="ded-e2e-") as work:
        for n in agents:
            rows += measure_agents(models, n, warmup, repeats, Path(work))
    load_end = os.getloadavg()
    return {
        "model": f"shipped {shipped_checkpoint().stem}", "checkpoint": shipped_checkpoint().name, "presets": list(presets),
        "checkpoints": [path.name for path in checkpoints], "threads": torch.get_num_threads(),
        "torch": torch.__version__, "repeats": repeats, "warmup": warmup, "cpu_count": os.cpu_count(),
        "load_average_start": [round(v, 2) for v in load_start], "load_average_end": [round(v, 2) for v in load_end],
        "seconds": round(time.perf_counter() - began, 1),
        "scenes": ("crowded_recording: a synthetic classic NGSIM .txt per N, N vehicles on 5 lanes all present "
                   "in every frame, written to a temporary folder and read with read_ngsim; every scene and "
                   "frame holds exactly N agents"),
        "paths": {
            "predict": "ded predict's loop per scene at batch size 1 (scene built by the loader, model.predict "
                       "with keyed noise, PredictionWriter.write's export rows); excludes reading the file, the "
                       "cache build (cache_build_ms, per file) and the file write (file_write_ms_per_scene)",
            "predict_batch16": "the same at ded predict's default --batch-size 16: a batch's ms / 16",
            "streaming": "Predictor.update(frame) + predict() per frame via replay_recording, every agent, "
                         "after 31 + warmup frames",
            "model_only": "measure_latency: model(batch) on the prebuilt first scene of the recording",
        },
        "rows": rows, **provenance(),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, nargs="+", default=None, help="default 50 100 150 300; with --pair 150")
    parser.add_argument("--repeats", type=int, default=20, help="scenes / frames timed per path (default 20)")
    parser.add_argument("--warmup", type=int, default=3, help="scenes / frames run first, untimed (default 3)")
    parser.add_argument("--samplers", type=sampler_argument, nargs="+", default=[Sampler(), Sampler(8, 3)],
                        help="'stored' (the shipped model's M = 16, S = 5) and / or M,S, or none (default: stored 8,3)")
    parser.add_argument("--presets", nargs="+", default=[], metavar="MODEL",
                        help="also these registry entries at their CPU presets, fresh weights (e.g. ded ded-ahead)")
    parser.add_argument("--checkpoints", type=Path, nargs="+", default=[], metavar="CKPT",
                        help="also these checkpoints, each at its stored sampler (e.g. both shipped models)")
    parser.add_argument("--pair", nargs=2, metavar=("FIRST", "SECOND"), default=None,
                        help="only these two, interleaved scene by scene (a registry name, fresh weights, or a "
                             "checkpoint path, with @resolved for its overlaps resolved, @resolved-all for every scene sample's); SECOND's time over FIRST's")
    parser.add_argument("--out", type=Path, default=None,
                        help="the JSON (default benchmarks/out/e2e-latency.json, with --pair e2e-latency-paired.json)")
    parser.add_argument("--quick", action="store_true", help="the short form for tests: 20 agents, 3 repeats, "
                        "1 warm-up, the stored sampler")
    args = parser.parse_args(argv)
    args.agents = args.agents or ([150] if args.pair else [50, 100, 150, 300])
    if args.quick:
        args.agents, args.repeats, args.warmup, args.samplers = [20], 3, 1, [Sampler()]
    if min(args.agents) < 1 or args.repeats < 1 or args.warmup < 0:
        parser.error("--agents and --repeats must be positive, --warmup not negative")
    if args.pair:
        out = args.out or Path("benchmarks/out/e2e-latency-paired.json")
        result = run_pair(tuple(args.pair), args.agents, args.repeats, args.warmup)
        write_result_json(result, out)
        print(f"load average (1, 5, 15 min) at the start {result['load_average_start']}, at the end "
              f"{result['load_average_end']}; torch {result['torch']}, 1 thread, commit "
              f"{result['git_commit'][:12]} -> {out}")
        return result
    args.out = args.out or Path("benchmarks/out/e2e-latency.json")
    result = run(args.agents, args.repeats, args.warmup, args.samplers, tuple(args.presets), tuple(args.checkpoints))
    write_result_json(result, args.out)
    print(f"load average (1, 5, 15 min) at the start {result['load_average_start']}, at the end "
          f"{result['load_average_end']}; torch {result['torch']}, {result['threads']} thread, commit "
          f"{result['git_commit'][:12]} -> {args.out}")
    return result


if __name__ == "__main__":
    main()
