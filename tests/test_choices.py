"""Choices stored with the model (rolnn.core.choices): computed once per key, read back, recomputed on a new key
or on revalidation, refused when edited; the puppet's stored gain scale equals its recomputation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rolnn.core.choices import array_fingerprint, code_fingerprint, key_hash, model_fingerprint, stored_choice


def test_a_choice_is_computed_once_per_key_and_recomputed_on_revalidation(tmp_path, monkeypatch, capsys):
    calls = []

    def compute(x: float):
        def run():
            calls.append(x)
            return {"k": x, "sweep": {0.5: [1.0, 2.0]}}
        return run

    decode = lambda d: (d["k"], {float(k): v for k, v in d["sweep"].items()})  # noqa: E731
    first = stored_choice("demo", {"model": "a"}, compute(1.0), decode=decode, folder=tmp_path)
    again = stored_choice("demo", {"model": "a"}, compute(99.0), decode=decode, folder=tmp_path)
    assert first == again == (1.0, {0.5: [1.0, 2.0]}) and calls == [1.0]  # read back, not recomputed
    other = stored_choice("demo", {"model": "b"}, compute(2.0), decode=decode, folder=tmp_path)
    assert other[0] == 2.0 and calls == [1.0, 2.0]
    stored = json.loads((tmp_path / "demo.json").read_text())
    assert set(stored) == {key_hash({"model": "a"}), key_hash({"model": "b"})}
    assert "demo.json" in json.loads((tmp_path / "MANIFEST.json").read_text())  # its sha256, like the weights'
    monkeypatch.setenv("ROLNN_REVALIDATE", "1")
    assert stored_choice("demo", {"model": "a"}, compute(3.0), decode=decode, folder=tmp_path)[0] == 3.0
    assert "changed on revalidation" in capsys.readouterr().out
    monkeypatch.delenv("ROLNN_REVALIDATE")
    assert stored_choice("demo", {"model": "a"}, compute(4.0), decode=decode, folder=tmp_path)[0] == 3.0
    (tmp_path / "demo.json").write_text((tmp_path / "demo.json").read_text().replace("3.0", "0.1"))
    with pytest.raises(ValueError, match="fail their manifest.*restore them from git"):
        stored_choice("demo", {"model": "a"}, compute(5.0), folder=tmp_path)
    with pytest.raises(TypeError, match="JSON data"):
        stored_choice("other", {"model": "a"}, lambda: object(), folder=tmp_path)


def test_fingerprints_follow_the_weights_the_data_and_the_code():
    torch.manual_seed(0)
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    b.load_state_dict(a.state_dict())
    assert model_fingerprint(a) == model_fingerprint(b)
    with torch.no_grad():
        b.bias[0] += 1e-6
    assert model_fingerprint(a) != model_fingerprint(b)
    x = np.arange(6.0).reshape(2, 3)
    assert array_fingerprint(x) == array_fingerprint(x.copy()) != array_fingerprint(x.reshape(3, 2))
    assert array_fingerprint(x * (1 + 1e-15)) == array_fingerprint(x) != array_fingerprint(x + 1e-5)
    assert code_fingerprint(stored_choice) != code_fingerprint(model_fingerprint)


def test_a_model_fingerprint_ignores_the_round_off_of_loading_and_dtype():
    """The load-time re-projection of the encoder rounds differently with the BLAS threads (~1e-16): the same
    file must key its stored choices the same in a chapter and in a fresh process."""
    from rolnn.core.model import load_pretrained

    torch.manual_seed(0)
    a = torch.nn.Linear(3, 2).double()
    b = torch.nn.Linear(3, 2).double()
    b.load_state_dict(a.state_dict())
    with torch.no_grad():
        b.weight.mul_(1 + 1e-15)
    assert model_fingerprint(a) == model_fingerprint(b) == model_fingerprint(a.float())
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = model_fingerprint(load_pretrained("pendulum", "final"))
        torch.set_num_threads(2)
        two = model_fingerprint(load_pretrained("pendulum", "final"))
    finally:
        torch.set_num_threads(threads)
    assert one == two
