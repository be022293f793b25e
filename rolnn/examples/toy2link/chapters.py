"""The "your own system" chapter (07) for the book's registry (:mod:`rolnn.chapters`): its results file, its sanity
check (assert statements, run by ``tests/test_notebooks.py``), what it needs and its time (on a fresh clone it trains
its model, ~100 s; later it reads it from the cache).
"""

from __future__ import annotations

import numpy as np

from rolnn.chapters import Chapter, register


def check_own_system(r: dict) -> None:
    assert r["epochs"] >= 1 and r["training_seconds"] > 0 and np.isfinite(r["final_loss"])
    assert 0 <= r["identity_residual"] < 1e-5  # rho o phi = id by construction (float32 weights)
    assert r["reconstruction_rmse"]["q"] >= 0 and r["motion_0.1s"] > 0 and r["rollout_rmse_q_0.1s"] >= 0
    assert len(r["latent_gains"]["Kp"]) == len(r["latent_gains"]["Kd"]) == 2
    assert all(k > 0 for k in r["latent_gains"]["Kp"] + r["latent_gains"]["Kd"])
    assert r["initial_error"] > 0 and set(r["final_error"]) == {"rolnn", "pd"}
    assert [c["reproduced"] for c in r["claims"]] == [r["rollout_rmse_q_0.1s"] < r["motion_0.1s"],
                                                       r["final_error"]["rolnn"] < r["final_error"]["pd"]]


register(Chapter("07_your_own_system", ("own_system",), {"own_system": check_own_system},
                 warm_up=("fused_kernels",), seconds=18))
