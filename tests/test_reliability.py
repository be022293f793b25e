"""Nothing silent: hostile but fair inputs give clear errors (naming the problem and the remedy) or are rebuilt, and
a resumed training is bitwise the uninterrupted one."""

from __future__ import annotations

import json
import math
import re
import shutil
import warnings

import numpy as np
import pytest
import torch

from rolnn.control import PD, ConstantReference, Diverged, validate_gain
from rolnn.core.checkpoints import checkpoint_dir, verify_checkpoint
from rolnn.core.model import ROLNN, ModelConfig, load_pretrained
from rolnn.core.training import TrainSettings, Windows, train
from rolnn.params import Param, check_parameters
from rolnn.systems.pendulum.config import DataSettings, pendulum_params
from rolnn.systems.pendulum.mechanics import AugmentedPendulum

TINY = {"pendulum": ModelConfig(dims=(6, 4, 2), hidden=(8, 8)),
        "puppet": ModelConfig(dims=(9, 6, 3), hidden=(8, 8), n_inputs=2, actuation_hidden=(8, 8))}


def tiny_windows(system: str, seed: int = 0, n: int = 8, horizon: int = 3) -> Windows:
    cfg = TINY[system]
    g = torch.Generator().manual_seed(seed)
    width = cfg.dims[0] if cfg.n_inputs is None else cfg.n_inputs
    return Windows(q=0.3 * torch.randn(n, horizon + 1, cfg.dims[0], generator=g),
                   qd=torch.randn(n, horizon + 1, cfg.dims[0], generator=g),
                   tau=torch.randn(n, horizon, width, generator=g))


def tiny_settings(epochs: int, system: str = "pendulum") -> TrainSettings:
    return TrainSettings(n_windows=8, horizon=3, epochs=epochs, batch_size=4, checkpoint_every=2, snapshots=(0,),
                         hold="latent" if system == "puppet" else "force")


def run(tmp_path, system: str, epochs: int, windows: Windows | None = None, config: ModelConfig | None = None,
        **kw) -> tuple[ROLNN, list[dict]]:
    return train(windows or tiny_windows(system), tmp_path / "run", tiny_settings(epochs, system),
                 config or TINY[system], manifest=tmp_path / "MANIFEST.json", progress=False, **kw)


# --------------------------------------------------------------------------- 1. the model config is protected
def test_edited_config_is_detected(tmp_path):
    model = ROLNN.from_config(TINY["pendulum"])
    path = model.save(tmp_path / "m.pt", manifest=tmp_path / "MANIFEST.json")
    ROLNN.load(path, manifest=tmp_path / "MANIFEST.json")
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["config"]["activation_t"] = 0.5
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"m\.json is corrupted or was modified.*git checkout"):
        ROLNN.load(path, manifest=tmp_path / "MANIFEST.json")


# --------------------------------------------------------------------------- 2. resume checks
def test_resume_refuses_another_model_config(tmp_path):
    run(tmp_path, "pendulum", 2)
    other = ModelConfig(**{**TINY["pendulum"].to_dict(), "activation_t": 0.5})
    with pytest.raises(ValueError, match="another model config.*activation_t.*--fresh"):
        run(tmp_path, "pendulum", 4, config=other)


def test_resume_refuses_other_training_data(tmp_path):
    run(tmp_path, "pendulum", 2)
    with pytest.raises(ValueError, match="trained on other windows.*data seed"):
        run(tmp_path, "pendulum", 4, windows=tiny_windows("pendulum", seed=1))


def test_resume_refuses_a_checkpoint_without_its_record(tmp_path):
    run(tmp_path, "pendulum", 2)
    ck_path = tmp_path / "run" / "checkpoint.pt"
    ck = torch.load(ck_path, weights_only=True)
    del ck["meta"]
    torch.save(ck, ck_path)
    with pytest.raises(ValueError, match=r"corrupted or was modified"):  # the manifest catches the edit first
        run(tmp_path, "pendulum", 4)
    from rolnn.core.checkpoints import record_in_manifest
    record_in_manifest(ck_path, tmp_path / "MANIFEST.json")  # even a consistently re-recorded one is refused
    with pytest.raises(ValueError, match="no record of its settings and model config"):
        run(tmp_path, "pendulum", 4)


def test_resume_of_an_unrecorded_checkpoint_needs_adoption(tmp_path):
    run(tmp_path, "pendulum", 2)
    ck_path = tmp_path / "run" / "checkpoint.pt"
    ck = torch.load(ck_path, weights_only=True)
    del ck["meta"]["windows_sha256"]  # as written before the record existed
    torch.save(ck, ck_path)
    entries = json.loads((tmp_path / "MANIFEST.json").read_text())
    del entries["run/checkpoint.pt"]
    (tmp_path / "MANIFEST.json").write_text(json.dumps(entries))
    with pytest.raises(ValueError, match="not listed in .*adopt_unrecorded=True"):
        run(tmp_path, "pendulum", 4)
    _, log = run(tmp_path, "pendulum", 4, adopt_unrecorded=True)
    assert log[-1]["epoch"] == 4
    assert "windows_sha256" in torch.load(ck_path, weights_only=True)["meta"]


def test_resume_accepts_windows_regenerated_with_round_off_and_records_it(tmp_path):
    """The same data regenerated on another machine differ in the last bits (the sha256 changes): the resume goes on
    when the fingerprints agree within round-off, records it in the log, and still refuses other data."""
    w = tiny_windows("pendulum")
    run(tmp_path, "pendulum", 2, windows=w)
    g = torch.Generator().manual_seed(5)
    bumped = Windows(q=w.q * (1 + 1e-7 * torch.randn(w.q.shape, generator=g)), qd=w.qd, tau=w.tau)
    assert not torch.equal(bumped.q, w.q)
    _, log = run(tmp_path, "pendulum", 4, windows=bumped)
    assert log[-1]["epoch"] == 4
    meta = json.loads((tmp_path / "run" / "log.json").read_text())["meta"]
    (entry,) = meta["resumed_on_regenerated_windows"]
    assert entry["epoch"] == 2 and entry["fingerprint_checked"] and entry["sha256_before"] != entry["sha256_after"]
    scaled = Windows(q=w.q * 1.001, qd=w.qd, tau=w.tau)  # a real change of the data, however small
    with pytest.raises(ValueError, match="fingerprints differ beyond round-off"):
        run(tmp_path, "pendulum", 6, windows=scaled)


def test_a_checkpoint_without_fingerprint_on_changed_windows_needs_adoption(tmp_path):
    w = tiny_windows("pendulum")
    run(tmp_path, "pendulum", 2, windows=w)
    ck_path = tmp_path / "run" / "checkpoint.pt"
    ck = torch.load(ck_path, weights_only=True)
    del ck["meta"]["windows_fingerprint"]  # as written before the fingerprint existed
    torch.save(ck, ck_path)
    from rolnn.core.checkpoints import record_in_manifest
    record_in_manifest(ck_path, tmp_path / "MANIFEST.json")
    bumped = Windows(q=w.q * (1 + 1e-7), qd=w.qd, tau=w.tau)
    with pytest.raises(ValueError, match="no round-off-tolerant fingerprint.*adopt_unrecorded=True"):
        run(tmp_path, "pendulum", 4, windows=bumped)
    _, log = run(tmp_path, "pendulum", 4, windows=bumped, adopt_unrecorded=True)
    meta = json.loads((tmp_path / "run" / "log.json").read_text())["meta"]
    assert log[-1]["epoch"] == 4 and meta["resumed_on_regenerated_windows"][0]["fingerprint_checked"] is False
    assert "windows_fingerprint" in meta


# --------------------------------------------------------------------------- 3. bitwise resume
@pytest.mark.parametrize("system", ["pendulum", "puppet"])
def test_interrupted_and_resumed_equals_uninterrupted_bitwise(tmp_path, system):
    whole, _ = run(tmp_path / "a", system, 6)
    run(tmp_path / "b", system, 2)
    resumed, log = run(tmp_path / "b", system, 6)
    assert [e["epoch"] for e in log] == list(range(7))
    for (k, v), (_, w) in zip(whole.state_dict().items(), resumed.state_dict().items(), strict=True):
        assert torch.equal(v, w), k


# --------------------------------------------------------------------------- 4. checkpoint and log cross-checked
def test_bit_flip_in_the_resumable_checkpoint_is_refused(tmp_path):
    run(tmp_path, "pendulum", 2)
    ck_path = tmp_path / "run" / "checkpoint.pt"
    raw = bytearray(ck_path.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    ck_path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=r"checkpoint\.pt is corrupted or was modified"):
        run(tmp_path, "pendulum", 4)


def test_stale_log_is_refused(tmp_path):
    run(tmp_path, "pendulum", 4)
    log_path = tmp_path / "run" / "log.json"
    log = json.loads(log_path.read_text())
    log["epochs"] = log["epochs"][:3]  # ends at epoch 2, the checkpoint is at 4
    log_path.write_text(json.dumps(log))
    from rolnn.core.checkpoints import record_in_manifest
    record_in_manifest(log_path, tmp_path / "MANIFEST.json")
    with pytest.raises(ValueError, match="does not cover the checkpoint's 4 epochs"):
        run(tmp_path, "pendulum", 6)


# --------------------------------------------------------------------------- 5. corrupt caches are rebuilt
def test_bit_flip_in_a_compressed_data_cache_is_rebuilt(tmp_path):
    from rolnn.systems.pendulum.data import cache_path, generate_dataset

    settings = DataSettings(n_unforced=1, n_regulation=0, n_tracking=0, duration=0.05)
    params = pendulum_params("paper")
    ds = generate_dataset(settings, params, directory=tmp_path, progress=False, workers=1)
    path = cache_path(settings, params, tmp_path)
    raw = bytearray(path.read_bytes())
    start = raw.find(b"q.npy") + 64  # inside the compressed stream of the first array
    for i in range(start, start + 16):
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.warns(RuntimeWarning, match="unreadable or corrupt.*regenerating"):
        again = generate_dataset(settings, params, directory=tmp_path, progress=False, workers=1)
    np.testing.assert_array_equal(again.q, ds.q)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        generate_dataset(settings, params, directory=tmp_path, progress=False, workers=1)  # the rebuilt file loads


def test_cut_short_puppet_cache_is_rebuilt(tmp_path):
    from rolnn.systems.puppet.data import generate_puppet_dataset

    kw = {"duration": 0.5, "record_hz": 20.0, "combos": [(0, 0)], "directory": tmp_path, "progress": False}
    ds = generate_puppet_dataset(**kw)
    path = next(tmp_path.glob("puppet_*.npz"))
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["q_rec"] = arrays["q_rec"][:, :-2]  # the right hash, the wrong shape
    np.savez_compressed(path, **arrays)
    with pytest.warns(RuntimeWarning, match="q_rec has shape"):
        again = generate_puppet_dataset(**kw)
    np.testing.assert_array_equal(again.q_rec, ds.q_rec)


# --------------------------------------------------------------------------- 6. a broken controller is a bug
def test_broken_controller_raises_and_divergence_is_recorded(pendulum, monkeypatch):
    from rolnn.systems.pendulum import experiments

    q0, qd0 = pendulum.h(np.zeros(15)), np.zeros(15)
    with pytest.raises(ValueError, match=r"shape \(3,\).*shape \(15,\)"):
        pendulum.simulate(lambda t, q, qd: np.zeros(3), duration=0.01, initial=(q0, qd0))
    with pytest.raises(Diverged, match="non-finite force"):
        pendulum.simulate(lambda t, q, qd: np.full(15, np.nan), duration=0.01, initial=(q0, qd0))

    class Broken:
        def __init__(self, *a, **k) -> None:
            pass

        def __call__(self, t, q, qd):
            return np.zeros(2)

    monkeypatch.setattr(experiments, "make_controller", lambda *a, **k: Broken())
    from rolnn.systems.pendulum.config import QUICK_SCALE
    from rolnn.systems.pendulum.setup import PendulumSetup

    setup = PendulumSetup.of(pendulum, ROLNN.from_config(ModelConfig(), dtype=torch.float64), QUICK_SCALE)
    with pytest.raises(ValueError, match="controller returned tau of shape"):
        experiments.run_regulation(setup, n_trials=1, duration=0.01, controllers=("pd",), progress=False)
    monkeypatch.setattr(experiments, "make_controller", lambda *a, **k: (lambda t, q, qd: np.full(15, np.inf)))
    res = experiments.run_regulation(setup, n_trials=1, duration=0.01, controllers=("pd",), progress=False)
    assert res.diverged["pd"] == [0]


# --------------------------------------------------------------------------- 7. references are validated
@pytest.mark.parametrize("bad, message", [
    (np.zeros(1), r"q_d of shape \(1,\)"), (0.0, r"q_d of shape \(\)"), (np.zeros(30), r"q_d of shape \(30,\)"),
    (np.zeros((2, 15)), r"q_d of shape \(2, 15\)"), (np.full(15, np.nan), "non-finite q_d"),
    (np.zeros(15, dtype=complex), "dtype complex"),
])
def test_reference_output_is_validated(bad, message):
    class Bad(ConstantReference):
        def __call__(self, t):
            return bad, np.zeros(15), np.zeros(15)

    ctrl = PD(np.ones(15), np.ones(15), Bad(np.zeros(15)))
    with pytest.raises(ValueError, match=message):
        ctrl(0.0, np.zeros(15), np.zeros(15))


def test_state_as_list_and_complex_gain():
    ctrl = PD(np.ones(15), np.ones(15), ConstantReference(np.zeros(15)))
    np.testing.assert_allclose(ctrl(0.0, [0.1] * 15, (0.0,) * 15), -0.1 * np.ones(15))
    with pytest.raises(ValueError, match="gain Kp must be real"):
        validate_gain(np.ones(15) + 1j, 15, "Kp")


# --------------------------------------------------------------------------- 8. notebook parameters
def test_notebook_parameters_are_checked():
    spec = {"quick": bool, "n_trials": Param(int, minimum=1), "variant": Param(str, choices=("paper", "coupled"))}
    check_parameters({"quick": True, "n_trials": 3, "variant": "paper", "np": np, "json": json}, **spec)
    with pytest.raises(ValueError, match=r"quick = 'no' \(str\) must be a bool"):
        check_parameters({"quick": "no", "n_trials": 3, "variant": "paper"}, **spec)
    with pytest.raises(ValueError, match="n_trials = -5 must be >= 1"):
        check_parameters({"quick": True, "n_trials": -5, "variant": "paper"}, **spec)
    with pytest.raises(ValueError, match=r"unknown notebook parameter\(s\) \['quik'\]; valid parameters: quick"):
        check_parameters({"quick": True, "n_trials": 3, "variant": "paper", "quik": True}, **spec)
    with pytest.raises(ValueError, match="must be one of"):
        check_parameters({"quick": True, "n_trials": 3, "variant": "papr"}, **spec)
    with pytest.raises(ValueError, match="n_trials is not defined"):
        check_parameters({"quick": True, "variant": "paper"}, **spec)


def test_run_notebooks_rejects_bad_parameters(capsys):
    import sys
    sys.path.insert(0, str(checkpoint_dir().parents[1] / "tools"))
    import run_notebooks

    for argv, message in ((["-p", "quick=yes"], "must be a Python literal"),
                          (["-p", "quik=True"], r"no notebook has the parameter\(s\) \['quik'\]"),
                          (["-p", "quick"], "write NAME=VALUE")):
        with pytest.raises(SystemExit):
            run_notebooks.main(argv)
        assert re.search(message, capsys.readouterr().err), argv


# --------------------------------------------------------------------------- 9. smaller defects
def test_durations_and_cli_arguments_are_checked():
    from rolnn.__main__ import main
    from rolnn.systems.pendulum.config import QUICK_SCALE, pendulum_params
    from rolnn.systems.pendulum.experiments import run_tracking
    from rolnn.systems.pendulum.mechanics import AugmentedPendulum
    from rolnn.systems.pendulum.setup import PendulumSetup

    setup = PendulumSetup.of(AugmentedPendulum(pendulum_params("paper")),
                             ROLNN.from_config(ModelConfig(), dtype=torch.float64), QUICK_SCALE)
    for bad in (0.0, math.nan):
        with pytest.raises(ValueError, match="duration must be a finite number of seconds"):
            run_tracking(setup, n_trials=1, duration=bad, progress=False)
    for argv in (["--epochs", "0"], ["--max-minutes", "nan"], ["--max-minutes", "-1"]):
        with pytest.raises(SystemExit):
            main(["train", *argv])


def test_load_finds_the_project_manifest_and_save_checks_first(tmp_path):
    model = ROLNN.load(checkpoint_dir() / "pendulum_coupled" / "final.pt")  # no manifest= given
    assert model.d == 3
    (tmp_path / "elsewhere").mkdir()
    with pytest.raises(ValueError, match="not inside the folder of the manifest"):
        model.save(tmp_path / "a" / "m.pt", manifest=tmp_path / "elsewhere" / "MANIFEST.json")
    assert not (tmp_path / "a" / "m.pt").exists()
    shutil.copy(checkpoint_dir() / "pendulum_coupled" / "final.pt", tmp_path / "lone.pt")
    shutil.copy(checkpoint_dir() / "pendulum_coupled" / "final.json", tmp_path / "lone.json")
    with pytest.raises(ValueError, match="no MANIFEST.json in .* or a folder above it"):
        ROLNN.load(tmp_path / "lone.pt")


def test_invalid_manifest_is_reported(tmp_path):
    model = ROLNN.from_config(TINY["pendulum"])
    path = model.save(tmp_path / "m.pt", manifest=tmp_path / "MANIFEST.json")
    (tmp_path / "MANIFEST.json").write_text("{not json")
    with pytest.raises(ValueError, match="unreadable or not valid JSON.*git checkout"):
        verify_checkpoint(path, tmp_path / "MANIFEST.json")


def test_puppet_simulate_inputs_are_checked():
    from rolnn.systems.puppet.scene import Puppet

    puppet = Puppet()
    with pytest.raises(ValueError, match="at least one physics step|>= one physics step"):
        puppet.simulate(lambda t, q, qd: np.zeros(3), 0.1 * puppet.params.timestep)
    qpos, qvel = puppet.initial_state()
    qpos = qpos.copy()
    qpos[0] = np.nan
    with pytest.raises(ValueError, match="initial state .* contains NaN"):
        puppet.simulate(lambda t, q, qd: np.zeros(3), 0.01, initial=(qpos, qvel))
    with pytest.raises(ValueError, match="controller returned tau of shape"):
        puppet.simulate(lambda t, q, qd: np.zeros(2), 0.01)


def test_pendulum_variant_model_pairs_load():
    """The committed runs load through their variants' names (a smoke check of the migration of the manifest)."""
    assert load_pretrained("pendulum_coupled", "final").n == 15
    assert AugmentedPendulum(pendulum_params("coupled")).variant == "coupled"


def test_diverged_medians_read_as_words():
    from rolnn.evaluation import fmt_value

    assert fmt_value(0.123456) == "0.123"
    assert fmt_value(float("inf"), 7, 10) == "diverged (7 of 10)"
    assert fmt_value(float("inf"), 2, 10, " s") == "not reached (2 of 10 diverged)"
    assert fmt_value(float("inf")) == "not reached"
