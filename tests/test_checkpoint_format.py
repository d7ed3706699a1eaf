"""The checkpoint format: format 4 at the top level with its checksums, format 1 (commit c8276d5) still
loads and scores exactly as it did, unknown and newer formats are refused with their version."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import small_ded_config
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ded.cli import main
from ded.config import load_config
from ded.errors import DedError
from ded.evaluation.evaluate import evaluate
from ded.models.base import TrajectoryModel
from ded.models.checkpoint import (
    FORMAT_VERSION,
    add_checksums,
    load_checkpoint,
    load_model,
    save_checkpoint,
)
from ded.models.checkpoint_checks import checksums_of, tensor_digest
from ded.models.ded.config import CalibrationConfig
from ded.models.ded.model import DED
from ded.models.diffusion import SamplerChange
from ded.models.registry import TRAINED

FIXTURES = Path(__file__).parent / "data" / "checkpoints-c8276d5"
EXPECTED = json.loads((FIXTURES / "expected.json").read_text())
METRICS = ("rmse_m", "rmse_ci95_m", "ade_m", "fde_m", "min_ade_m", "min_fde_m", "k", "mr_2m", "nll", "n_targets",
           "n_vehicles", "n_scenes")


class AsAtC8276d5(TrajectoryModel):
    """A model predicted as ded did at c8276d5: every agent of each scene (whatever is selected), its
    noise from torch's global generator (which ``evaluate`` seeds once), never keyed per prediction."""

    def __init__(self, model: TrajectoryModel) -> None:
        super().__init__()
        self.model = model
        self.name, self.most_likely = model.name, model.most_likely

    def predict(self, batch, select=None, noise_seed=None):
        return self.model.predict(batch, None, noise_seed=None)

    def describe(self) -> dict:
        return self.model.describe()

    def diffusion_settings(self):
        return self.model.diffusion_settings()


@pytest.mark.parametrize("name", ["ded", "mid", "pecnet"])
def test_a_format_1_checkpoint_scores_as_it_did_at_c8276d5(tiny_cache, name):
    raw = torch.load(FIXTURES / f"{name}.pt", weights_only=True)
    assert raw["format_version"] == 1 and "architecture" not in raw  # really the old layout
    model, payload = load_model(FIXTURES / f"{name}.pt")
    assert payload["format_version"] == FORMAT_VERSION and payload["architecture"] == name
    assert payload["upgraded_from_format"] == 1
    call = EXPECTED[name]["evaluate"]
    as_then = AsAtC8276d5(model)  # as then: every agent, one global generator
    assert sum(p.numel() for p in as_then.parameters()) == sum(p.numel() for p in model.parameters())
    result = evaluate(as_then, tiny_cache, call["partition"], stride=call["stride"], batch_size=call["batch_size"],
                      n_boot=call["n_boot"], seed=call["seed"])
    for key in METRICS:
        expected = EXPECTED[name][key]
        if expected is None:
            assert result[key] is None, key
        else:
            np.testing.assert_allclose(result[key], expected, rtol=1e-6, atol=1e-9, err_msg=key)
    if name != "pecnet":
        assert result["sampler"]["sampler"] == "ddim" and result["sampler"]["S"] == 10


def test_format_4_is_written_with_the_architecture_on_top_and_checksums(tmp_path):
    model = DED(small_ded_config(variant="variant2"))
    save_checkpoint(tmp_path / "m.pt", "ded", model, {"model": {}, "train": {}})
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    assert payload["format_version"] == 4 and payload["architecture"] == "ded"
    assert set(payload["checksums"]["state_dict"]) == set(payload["state_dict"])
    assert set(payload["checksums"]["fields"]) == set(payload) - {"state_dict", "checksums"}
    assert payload["model"] == "ded-variant2"
    assert "standardiser.mean" in payload["state_dict"] and "trained_steps" in payload["state_dict"]


@pytest.mark.parametrize("version, message", [(FORMAT_VERSION + 1, f"newer than the format {FORMAT_VERSION}"),
                                              ("x", f"'x' is not the format {FORMAT_VERSION}")])
def test_unknown_and_newer_formats_are_refused(tmp_path, version, message):
    payload = torch.load(FIXTURES / "pecnet.pt", weights_only=True)
    payload["format_version"] = version
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(DedError, match=message):
        load_checkpoint(tmp_path / "future.pt")


def test_only_sampling_settings_of_a_trained_model_may_be_overridden():
    model, _ = load_model(FIXTURES / "ded.pt", SamplerChange(sample_steps=3, num_samples=4))
    assert model.sampler_description()["S"] == 3 and model.sampler_description()["M"] == 4
    # a structural change cannot be written: the typed change holds the sampling fields only
    with pytest.raises(TypeError, match="diffusion_steps"):
        load_model(FIXTURES / "ded.pt", SamplerChange(diffusion_steps=50))
    with pytest.raises(TypeError, match="num_modes"):
        load_model(FIXTURES / "ded.pt", SamplerChange(num_modes=3))
    with pytest.raises(TypeError, match="a SamplerChange.*not key=value strings"):  # the old form, refused
        load_model(FIXTURES / "ded.pt", ["diffusion.num_samples=4"])
    with pytest.raises(DedError, match="no diffusion sampler"):
        load_model(FIXTURES / "pecnet.pt", SamplerChange(sample_steps=3))
    # S is DDIM's: asking for it with DDPM is an error, not silently ignored
    with pytest.raises(DedError, match="DDIM's S, but this model samples with DDPM"):
        load_model(FIXTURES / "ded.pt", SamplerChange(sampler="ddpm", sample_steps=3))
    # a bad value is refused once, where the change is applied, with the field (and the file) named
    with pytest.raises(DedError, match="ded.pt: num_samples must be positive, got 0"):
        load_model(FIXTURES / "ded.pt", SamplerChange(num_samples=0))
    # DED's calibration changes no weights and may be set too
    tuned, _ = load_model(FIXTURES / "ded.pt", calibration=CalibrationConfig(logit_weight=0.5, temperature=2))
    assert (tuned.config.calibration.logit_weight, tuned.config.calibration.temperature) == (0.5, 2.0)
    with pytest.raises(DedError, match="only sampling settings"):
        load_model(FIXTURES / "mid.pt", calibration=CalibrationConfig(logit_weight=0.5))
    with pytest.raises(ValueError, match="temperature must be positive"):
        CalibrationConfig(temperature=0.0)


@pytest.mark.parametrize("name", ["ded", "mid"])
def test_a_change_at_load_time_is_the_same_as_set_sampler(tiny_cache, name):
    from ded.data.scenes import SceneDataset, scene_loader

    change = SamplerChange(num_samples=5, sample_steps=4, eta=0.5)
    at_load, _ = load_model(FIXTURES / f"{name}.pt", change)
    afterwards, _ = load_model(FIXTURES / f"{name}.pt")
    assert afterwards.sampler_description() != at_load.sampler_description()
    afterwards.set_sampler(change)
    assert afterwards.config == at_load.config
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "val", stride=20), batch_size=4)))
    mask = batch.target_mask("val")
    first, second = at_load.predict(batch, mask, noise_seed=3), afterwards.predict(batch, mask, noise_seed=3)
    torch.testing.assert_close(first.trajectories, second.trajectories, rtol=0, atol=0)
    torch.testing.assert_close(first.probs, second.probs, rtol=0, atol=0)
    # and evaluate names the sampler it ran at, the model's own
    result = evaluate(at_load, tiny_cache, "val", stride=20, n_boot=10, seed=3)
    assert result["sampler"] == at_load.sampler_description() and result["sampler"]["M"] == 5


def test_a_format_1_run_is_not_resumed_but_can_be_fine_tuned(tiny_cache, tmp_path):
    from ded.training.train import plan_run

    run = tmp_path / "old-run"
    (run / "lightning").mkdir(parents=True)
    (run / "best.pt").write_bytes((FIXTURES / "mid.pt").read_bytes())
    (run / "lightning" / "last.ckpt").write_bytes(b"")
    with pytest.raises(DedError, match="older ded.*--init-from"):
        plan_run(tiny_cache.root, run, resume=True)
    plan = plan_run(tiny_cache.root, tmp_path / "new-run", init_from=run / "best.pt")
    assert plan.architecture == "mid" and "diffusion.denoiser.out.weight" in plan.init_state


def test_resume_keeps_the_run_config_unless_a_block_or_preset_is_named(tiny_cache, tmp_path):
    from ded.config import to_dict
    from ded.training.config import resolve_run_config
    from ded.training.train import plan_run

    run = tmp_path / "run"
    config = resolve_run_config("ded", preset="ded-demo", overrides=["train.max_epochs=1", "model.num_modes=2"])
    save_checkpoint(run / "best.pt", "ded", DED(config.model), to_dict(config))
    kept = plan_run(tiny_cache.root, run, resume=True).config
    assert kept.train.max_epochs == 1 and kept.model.num_modes == 2
    blocked = plan_run(tiny_cache.root, run, resume=True, train_block="real").config
    assert blocked.train.max_steps == 3000 and blocked.model.num_modes == 2  # the run's model, the real block
    preset = plan_run(tiny_cache.root, run, resume=True, preset="ded-demo").config
    assert preset.train.max_epochs == 6 and preset.model.num_modes == 6  # the preset, as a new run


# ----------------------------------------------------------------------------- issue 32: payloads verified
DAMAGE = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def checkpoints(tiny_cache, tmp_path_factory):
    """A checkpoint of every trained architecture of the registry (tiny; gbt fitted), by name."""
    from helpers import build

    from ded.config import to_dict
    from ded.data.scenes import SceneDataset, scene_loader
    from ded.training.config import RunConfig

    batches = list(scene_loader(SceneDataset(tiny_cache, "train", stride=10), batch_size=8))
    val = list(scene_loader(SceneDataset(tiny_cache, "val", stride=10), batch_size=8))
    folder = tmp_path_factory.mktemp("kinds")
    paths = {}
    for name in TRAINED:
        model = build(name, batches, val)
        paths[name] = folder / f"{name}.pt"
        save_checkpoint(paths[name], name, model, to_dict(RunConfig(model=model.config)), {"train": {}})
    return paths


def _digests(payload: dict) -> dict:
    return {k: tensor_digest(v) for k, v in payload["state_dict"].items()}


def _one_line_exit_2(path: Path, cache_root: Path, out: Path, capsys, *expected: str) -> str:
    """`ded predict` with the checkpoint: exit 2, one error line naming the file, nothing written."""
    code = main(["predict", str(cache_root.parent / "synthetic.txt"), "--checkpoint", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert str(path) in err, err
    for text in expected:
        assert text in err, err
    assert not out.exists()
    return err


@pytest.mark.parametrize("name", TRAINED)
def test_every_checkpoint_kind_is_verified_before_it_is_used(checkpoints, tiny_cache, tmp_path, capsys, name):
    """A changed tensor, a changed field, a removed checksum record, no config, a list for the state, NaN
    weights, a state that does not fit: each one line naming the file (and the field), exit 2."""
    original = torch.load(checkpoints[name], weights_only=True)
    assert load_checkpoint(checkpoints[name])["checksums_verified"] is True
    key = next(k for k, v in original["state_dict"].items() if v.is_floating_point() and v.numel())

    def written(payload: dict, reseal: bool = False) -> Path:
        payload = {**payload}
        if reseal:  # a payload whose checksums agree with it: the checks after the checksums are reached
            payload["checksums"] = checksums_of(payload)
        path = tmp_path / f"damaged-{len(list(tmp_path.iterdir()))}.pt"
        torch.save(payload, path)
        return path

    out = tmp_path / "p.csv"
    changed = original["state_dict"][key].clone()
    changed.view(-1)[0] += 1.0
    _one_line_exit_2(written({**original, "state_dict": {**original["state_dict"], key: changed}}), tiny_cache.root,
                     out, capsys, f"tensor {key} fails its checksum")
    config = copy.deepcopy(original["config"])
    config["model"]["_edited"] = 1
    _one_line_exit_2(written({**original, "config": config}), tiny_cache.root, out, capsys, "field config fails")
    _one_line_exit_2(written({k: v for k, v in original.items() if k != "checksums"}), tiny_cache.root, out, capsys,
                     "no checksum record")
    _one_line_exit_2(written({k: v for k, v in original.items() if k != "config"}, reseal=True), tiny_cache.root, out,
                     capsys, "no config")
    _one_line_exit_2(written({**original, "state_dict": list(original["state_dict"].values())}),
                     tiny_cache.root, out, capsys, "not a dict of tensors")
    nan = {**original["state_dict"], key: torch.full_like(original["state_dict"][key], float("nan"))}
    _one_line_exit_2(written({**original, "state_dict": nan}, reseal=True), tiny_cache.root, out, capsys,
                     f"tensor {key} holds", "non-finite")
    missing = {k: v for k, v in original["state_dict"].items() if k != key}
    missing["unexpected.weight"] = torch.zeros(2)
    _one_line_exit_2(written({**original, "state_dict": missing}, reseal=True), tiny_cache.root, out, capsys,
                     f"missing {key}", "unexpected unexpected.weight")
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    _one_line_exit_2(empty, tiny_cache.root, out, capsys, "not a readable checkpoint")


@pytest.mark.parametrize("name", TRAINED)
def test_any_flipped_byte_or_cut_is_refused_or_changes_nothing(checkpoints, tmp_path_factory, name):
    """Fuzzing: a byte flipped anywhere in the file, or the file cut anywhere, is refused with an error
    naming the file, or (a byte of the zip's padding) loads with every tensor exactly as saved."""
    data = checkpoints[name].read_bytes()
    expected = _digests(torch.load(checkpoints[name], weights_only=True))

    @DAMAGE
    @given(at=st.integers(0, len(data) - 1), bit=st.integers(0, 7), cut=st.booleans())
    def check(at: int, bit: int, cut: bool) -> None:
        damaged = bytearray(data[:at] if cut else data)
        if not cut:
            damaged[at] ^= 1 << bit
        path = tmp_path_factory.mktemp("flip") / "m.pt"
        path.write_bytes(bytes(damaged))
        try:
            model, payload = load_model(path)
        except DedError as error:
            assert str(path) in str(error) and "\n" not in str(error)
            return
        assert _digests(payload) == expected and payload["checksums_verified"]

    check()


def test_a_gbt_booster_text_is_checked_before_lightgbm_parses_it(checkpoints, tiny_cache):
    """Cut short, a non-number or NaN or 1e308 in leaf_value, a child outside the tree: refused naming the
    booster (LightGBM's parser crashed the process on the first two: exit 139 and 134)."""
    from ded.data.scenes import SceneDataset, scene_loader
    from ded.models.baselines.gbt import GBTConfig, GradientBoostedTrees

    model, _ = load_model(checkpoints["gbt"])
    state = dict(model.state_dict())
    text = bytes(state["booster_x_step05"].numpy()).decode()
    batch = next(iter(scene_loader(SceneDataset(tiny_cache, "test", stride=10), batch_size=2)))
    first_leaves = text[text.index("leaf_value="):].split("\n")[0]
    damages = {
        "cut short": text[: len(text) // 3],
        "a word in leaf_value": text.replace(first_leaves, first_leaves.replace("=", "=x", 1), 1),
        "NaN in leaf_value": text.replace(first_leaves, _first_value_replaced(first_leaves, "nan"), 1),
        "1e308 in leaf_value": text.replace(first_leaves, _first_value_replaced(first_leaves, "1e308"), 1),
        "a child outside the tree": text.replace("left_child=", "left_child=9999 ", 1),
    }
    for damaged in damages.values():
        state["booster_x_step05"] = torch.from_numpy(np.frombuffer(damaged.encode(), dtype=np.uint8).copy())
        broken = GradientBoostedTrees(model.config)
        broken.load_state_dict(state)
        with pytest.raises(DedError, match="booster_x_step05: the booster text is not a whole LightGBM model"):
            broken.predict(batch)
    for bad in ({"num_leaves": 200000}, {"lambda_l2": -1.0}, {"lambda_l2": float("nan")}):
        with pytest.raises(DedError, match="GBTConfig"):
            load_config(GBTConfig, bad)


def _first_value_replaced(line: str, value: str) -> str:
    name, values = line.split("=", 1)
    return f"{name}={' '.join([value, *values.split()[1:]])}"


def test_the_shipped_weights_carry_checksums_and_their_cards_check_them(tmp_path, monkeypatch):
    """Both shipped files are format 4 with checksums (re-saved from format 3, tensors bit-identical: the
    record is of the tensors as trained), and the card's sha256 is checked whenever the file is used."""
    from ded.models import shipped

    for name in shipped.SHIPPED_NAMES:
        path = shipped.shipped_checkpoint(name)
        payload = load_checkpoint(path)
        assert payload["format_version"] == FORMAT_VERSION and payload["checksums_verified"]
        card = shipped.shipped_card(name)
        assert card["bytes"] == path.stat().st_size and len(card["sha256"]) == 64
        copied = tmp_path / f"{name}.pt"
        copied.write_bytes(path.read_bytes()[:-1] + bytes([path.read_bytes()[-1] ^ 1]))
        with pytest.raises(DedError, match="is not the file its card describes"):
            shipped.check_against_card(copied, card)
        with pytest.raises(DedError, match="card has no sha256"):
            shipped.check_against_card(path, {k: v for k, v in card.items() if k != "sha256"})


def test_a_format_3_checkpoint_loads_unverified_and_add_checksums_keeps_its_tensors(checkpoints, tmp_path):
    payload = torch.load(checkpoints["ded"], weights_only=True)
    old = {k: v for k, v in payload.items() if k != "checksums"} | {"format_version": 3}
    torch.save(old, tmp_path / "v3.pt")
    read = load_checkpoint(tmp_path / "v3.pt")
    assert read["checksums_verified"] is False and read["format_version"] == FORMAT_VERSION
    assert "upgraded_from_format" not in read  # the same layout: a run of it resumes
    add_checksums(tmp_path / "v3.pt", tmp_path / "v4.pt")
    again = load_checkpoint(tmp_path / "v4.pt")
    assert again["checksums_verified"] is True and _digests(again) == _digests(payload)


BOOSTER_FUZZ = r"""
import random, sys
import numpy as np, lightgbm
from ded.errors import DedError
from ded.models.baselines.gbt_features import FEATURE_NAMES
from ded.models.baselines.gbt_text import check_booster_text
rng = np.random.default_rng(0)
X = rng.normal(size=(400, len(FEATURE_NAMES)))
X[rng.random(X.shape) < 0.1] = np.nan
booster = lightgbm.train({"objective": "regression", "verbosity": -1, "num_leaves": 8, "min_data_in_leaf": 5},
                         lightgbm.Dataset(X, X[:, 0] * 2, feature_name=list(FEATURE_NAMES)), num_boost_round=4)
text = booster.model_to_string().encode()
random.seed(int(sys.argv[1]))
passed = refused = 0
for _ in range(int(sys.argv[2])):
    damaged = bytearray(text)
    at = random.randrange(len(damaged))
    kind = random.choice(["flip", "cut", "digit", "delete"])
    if kind == "flip":
        damaged[at] ^= 1 << random.randrange(8)
    elif kind == "cut":
        damaged = damaged[:at]
    elif kind == "digit":
        damaged[at] = ord(random.choice("0123456789-.e"))
    else:
        del damaged[at:at + random.randrange(1, 20)]
    try:
        checked = check_booster_text(bytes(damaged), "fuzz", FEATURE_NAMES)
    except DedError:
        refused += 1
        continue
    passed += 1
    assert np.isfinite(lightgbm.Booster(model_str=checked).predict(X)).all()
print(passed, refused)
"""


def test_no_damage_to_a_booster_text_reaches_lightgbm_as_a_crash(tmp_path):
    """Fuzzing (seeded, in a child process so that a crash is a failure, not the end of the suite): 200
    flips, cuts, digit changes and deletions of a booster text; each is refused or, checked and re-written,
    parses and predicts finite values (given to LightGBM unchecked, 31 of 200 such texts of a like model
    crashed the process with signal 11 or 6)."""
    import os
    import subprocess
    import sys

    script = tmp_path / "fuzz.py"
    script.write_text(BOOSTER_FUZZ)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(script), "0", "200"], capture_output=True, text=True, env=env,
                          timeout=300)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    passed, refused = map(int, done.stdout.split()[-2:])
    assert passed + refused == 200 and refused > 50 and passed > 20
