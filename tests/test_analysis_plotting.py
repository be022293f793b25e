"""Known answers for the analysis helpers; every plotting function returns a Figure."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from matplotlib.figure import Figure

from rolnn import plotting
from rolnn.evaluation import energy_balance, pca_reconstruction_rmse
from rolnn.systems.pendulum import plots as pendulum_plots
from rolnn.systems.pendulum.analysis import mesh_floor_rmse
from rolnn.systems.pendulum.config import DataSettings
from rolnn.systems.pendulum.data import generate_dataset
from rolnn.systems.puppet import plots as puppet_plots


def test_pca_rmse_known_answer(rng):
    basis = np.linalg.qr(rng.standard_normal((6, 2)))[0]
    x = rng.standard_normal((500, 2)) @ basis.T + 3.0  # an affine plane in R^6
    assert pca_reconstruction_rmse(x, 2) < 1e-12
    noise = 1e-2 * rng.standard_normal((500, 6))
    assert pca_reconstruction_rmse(x + noise, 2) == pytest.approx(1e-2 * np.sqrt(4 / 6), rel=0.15)


def test_mesh_floor_is_zero_without_mesh_motion(pendulum, rng):
    a = np.zeros((20, 15))
    a[:, :3] = rng.uniform(-1, 1, (20, 3))
    assert mesh_floor_rmse(pendulum, a) == 0.0
    a[:, 3:] = 0.01
    assert mesh_floor_rmse(pendulum, a) == pytest.approx(0.01 * np.sqrt(12 / 15), rel=1e-12)


def test_plots_return_figures(pendulum, tmp_path):
    ds = generate_dataset(DataSettings(n_unforced=1, n_regulation=1, n_tracking=1, duration=0.05),
                          directory=tmp_path, progress=False, workers=1)
    figs = [
        pendulum_plots.plot_pendulum_sketch(pendulum),
        pendulum_plots.plot_trajectory(ds.trajectory(0)),
        pendulum_plots.plot_energy_balance({"run": energy_balance(pendulum, ds.trajectory(1))}),
        pendulum_plots.plot_amplitudes(ds.kind, ds.q_aug),
        pendulum_plots.plot_dataset(pendulum, ds.kind, ds.q_aug),
    ]
    assert all(isinstance(f, Figure) for f in figs)
    path = plotting.save_figure(figs[0], "sketch", directory=tmp_path)
    assert path.is_file() and path.stat().st_size > 10_000
    for i, fig in enumerate(figs):  # the book's style: page width, readable text, print resolution
        plotting.save_figure(fig, f"fig{i}", directory=tmp_path)
        assert fig.get_size_inches()[0] <= plotting.PAGE_WIDTH_IN + 1e-9
        assert fig.dpi == plotting.FIGURE_DPI
        sizes = [t.get_fontsize() for t in fig.findobj(lambda a: hasattr(a, "get_fontsize"))]
        assert min(sizes) >= plotting.MIN_FONT_PT


def test_projection_identities_hold_and_can_fail(pendulum, rng):
    import torch

    from rolnn.core.model import ROLNN, ModelConfig
    from rolnn.evaluation import latent_structure_residuals, projection_identities

    model = ROLNN.from_config(ModelConfig(seed=2), dtype=torch.float64)
    z, zd = 0.5 * rng.standard_normal((20, 3)), rng.standard_normal((20, 3))
    ids = projection_identities(model, pendulum, z, zd)
    for key in ("rho_phi_minus_z", "drho_dphi_minus_I", "d2rho_identity", "E_perp_dphi", "dphi_E_perp_minus_P_diff",
                "delta_perp_orthogonal_rel", "three_terms_minus_definition_rel"):
        assert ids[key].max() < 1e-10, key
    assert np.all(ids["terms"] <= ids["bounds"])
    assert np.all(latent_structure_residuals(model, z, zd)["skew_rel"] < 1e-12)
    # a model whose weights left the biorthogonal manifold breaks the projection properties, and the checks see it
    with torch.no_grad():
        model.ae.weights[0][1].mul_(1.01)
    broken = projection_identities(model, pendulum, z, zd)
    assert broken["rho_phi_minus_z"].max() > 1e-4 and broken["drho_dphi_minus_I"].max() > 1e-3


def test_latent_coverage_inside_and_outside_the_data(tmp_path):
    from rolnn.core.model import load_pretrained
    from rolnn.evaluation import latent_coverage

    model = load_pretrained("pendulum", "best-available")
    ds = generate_dataset(DataSettings(n_unforced=2, n_regulation=1, n_tracking=1, duration=1.0), directory=tmp_path,
                          progress=False, workers=1)
    q, qd = ds.q.reshape(-1, 15)[::5], ds.qd.reshape(-1, 15)[::5]
    inside = latent_coverage(model, q, qd, q, qd)
    assert inside["fraction_outside"] <= 0.03 + 1e-12  # 3 axes x 1 % outside the 0.5-99.5 box at most
    assert inside["max_speed_over_train"] >= 1.0  # the data's maximum is above its 99th percentile
    far = latent_coverage(model, q, qd, q + 5.0, 30.0 * qd)
    assert far["fraction_outside"] == 1.0 and far["max_speed_over_train"] > 5.0


def test_feedforward_error_at_a_set_point(pendulum):
    """At rest the feedforward is the gravity alone: exact |g(q_d)|, and the nominal lift is
    d rho^T d phi^T g(phi(rho(q_d))) computed here independently."""
    import torch

    from rolnn.control import ConstantReference
    from rolnn.core.model import load_pretrained
    from rolnn.evaluation import feedforward_error

    model = load_pretrained("pendulum", "best-available")
    q_d = pendulum.h(np.r_[0.4, -0.3, 0.2, np.full(12, 0.003)])
    out = feedforward_error(model, pendulum, ConstantReference(q_d), np.array([0.0]))
    g = pendulum.dynamics_terms(q_d, np.zeros(15))[2]
    assert out["median_exact_norm"] == pytest.approx(np.linalg.norm(g), rel=1e-10)
    with torch.no_grad():
        z = model.encode(torch.tensor(q_d)[None])
        drho = model.encoder_jacobian(torch.tensor(q_d)[None])[0].numpy()
        q_m, dphi, _, _ = model.ae.decode_jet(z)
    g_m = pendulum.dynamics_terms(q_m[0].numpy(), np.zeros(15))[2]
    nominal = drho.T @ (dphi[0].numpy().T @ g_m)
    assert out["nominal_median_relative"] == pytest.approx(np.linalg.norm(nominal - g) / np.linalg.norm(g), rel=1e-6)
    learned = drho.T @ model.lnn.gravity(z)[0].detach().numpy()  # at rest the learned feedforward is the lifted g
    assert out["median_relative"] == pytest.approx(np.linalg.norm(learned - g) / np.linalg.norm(g), rel=1e-6)
    # no lift d rho^T tau beats the least-squares floor
    floor = np.linalg.norm(drho.T @ np.linalg.lstsq(drho.T, g, rcond=None)[0] - g) / np.linalg.norm(g)
    assert out["floor_median_relative"] == pytest.approx(floor, rel=1e-9)
    assert out["floor_median_relative"] <= min(out["median_relative"], out["nominal_median_relative"]) + 1e-12


def test_puppet_plots_return_figures(rng):
    frames = rng.integers(0, 255, (2, 3, 24, 20, 3), dtype=np.uint8)
    refs = rng.integers(0, 255, (2, 24, 20, 3), dtype=np.uint8)
    t = np.linspace(0, 1, 11)
    figs = [
        puppet_plots.plot_puppet_frames(frames, refs, [0.0, 0.5, 1.0], ["a (1 mm away)", "b"]),
        puppet_plots.plot_puppet_keypoint_frames(rng.standard_normal((2, 3, 117, 3)), rng.standard_normal((2, 117, 3)),
                                             [0.0, 0.5, 1.0], ["a (1 mm away)", "b"]),
        puppet_plots.plot_puppet_controls(t, [rng.standard_normal((11, 3))] * 2, ["a", "b"]),
        puppet_plots.plot_puppet_distances(t, {"rolnn": [np.abs(rng.standard_normal(11))] * 2,
                                           "other": [np.ones(11)] * 2}, ["a", "b"]),
        plotting.plot_images([refs[0], refs[1]], ["x", "y"]),
        puppet_plots.plot_actuation_check(rng.uniform(-1, 1, (2, 6)), rng.uniform(0.1, 10, (2, 6)), ["a", "b"],
                                      list("uvwxyz"), 0.25),
        puppet_plots.plot_actuation_check(np.full((2, 6), -1.0), np.full((2, 6), np.inf), ["a", "b"],
                                          list("uvwxyz"), 0.25, np.ones((2, 6), dtype=bool)),
        puppet_plots.plot_prediction_check(t, np.ones((2, 11)), 2 * np.ones((2, 11)), ["a", "b"]),
        puppet_plots.plot_prediction_check(t, np.where(t < 0.5, 1.0, np.inf) * np.ones((2, 1)),
                                           2 * np.ones((2, 11)), ["a", "b"], np.array([np.nan, 0.5])),
        plotting.plot_parameter_norms([{"epoch": e, "norm_potential": 1.0 / (e + 1), "norm_mass": 2.0}
                                       for e in range(5)]),
    ]
    assert all(isinstance(f, Figure) for f in figs)
    assert len(figs[0].axes) == 2 * 4  # 3 times + the reference column, per row
    # the row labels wrap at their parenthesis so that they fit a row of frames
    assert [f.axes[0].get_ylabel() for f in figs[:2]] == ["a\n(1 mm away)"] * 2
    with pytest.raises(ValueError, match="frames must be"):
        puppet_plots.plot_puppet_frames(frames[0], refs, [0.0], ["a"])
    with pytest.raises(ValueError, match="no norm_"):
        plotting.plot_parameter_norms([{"epoch": 0, "total": 1.0}])
    with pytest.raises(ValueError, match="cos and ratio"):
        puppet_plots.plot_actuation_check(np.zeros((2, 6)), np.ones((2, 5)), ["a", "b"], list("uvwxyz"), 0.25)


class _LinearDecoder:
    """A stand-in RO-LNN with a constant decoder Jacobian: phi(z) = A z, rho(q) = A^+ q."""

    n = 5

    def __init__(self, a: np.ndarray) -> None:
        self.a = torch.as_tensor(a, dtype=torch.float64)

    def encode(self, q: torch.Tensor) -> torch.Tensor:
        return q @ torch.linalg.pinv(self.a).T

    def decoder_jacobian(self, z: torch.Tensor) -> torch.Tensor:
        return self.a.expand(z.shape[0], *self.a.shape)


def test_designed_latent_gains_follow_the_axes(rng):
    """Known answer: with d phi = diag(2, 1, 3) stacked on zeros and K = 10 I, the pullback is diag(40, 10, 90), and
    each latent axis keeps its own gain (sorted eigenvalues would give z1 10 instead of 40)."""
    from rolnn.control import design_latent_gains, pullback_gains

    a = np.zeros((5, 3))
    a[:3, :3] = np.diag([2.0, 1.0, 3.0])
    model = _LinearDecoder(a)
    q = rng.standard_normal((20, 5))
    kp, kd = design_latent_gains(model, q, 10.0 * np.eye(5), 400 / 60)
    np.testing.assert_allclose(kd, [40.0, 10.0, 90.0])
    np.testing.assert_allclose(kp, 400 / 60 * kd)
    np.testing.assert_allclose(pullback_gains(model, q, 10.0 * np.eye(5))[0], np.diag([40.0, 10.0, 90.0]))
    with pytest.raises(ValueError, match="non-positive diagonal"):
        design_latent_gains(model, q, -np.eye(5), 1.0)


def test_error_bands_count_a_diverged_run_as_infinite_as_the_claims_do(tmp_path):
    """plotting.DIVERGED_RULE: the median over all runs, a diverged run (NaN) counted as +inf, not left out."""
    t = np.linspace(0.0, 1.0, 10)
    one = np.ones((4, 10))
    few, most = one.copy(), one.copy()
    few[0, 5:] = np.nan  # 1 of 4 diverged: the median stays finite
    most[:3, 5:] = np.nan  # 3 of 4: the median is infinite from t[5] on, so the curve stops there
    fig = plotting.plot_error_bands(t, {"rolnn": few, "pd": most}, "test", labels={"pd": "baseline"},
                                    dashed=("pd",))
    lines = fig.axes[0].get_lines()
    assert np.all(lines[0].get_ydata() == 1.0)
    assert np.all(np.isfinite(lines[1].get_ydata()[:5])) and np.all(np.isnan(lines[1].get_ydata()[5:]))
    assert lines[1].get_linestyle() == "--"
    names = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    assert names == ["RO-LNN (1 of 4 diverged)", "baseline (3 of 4 diverged)"]
    assert plotting.saved_figure("error_bands_test") is None
    plotting.save_figure(fig, "error_bands_test", directory=tmp_path)
    assert plotting.saved_figure("error_bands_test") is fig


def test_angle_histograms_show_a_few_epochs_and_the_median_of_every_one():
    rng = np.random.default_rng(0)
    angles = {e: np.radians(90.0 - rng.uniform(0, 60.0 / (1 + e / 250), 200)) for e in range(0, 3001, 250)}
    fig = plotting.plot_angle_histograms(angles)
    hist, curve = fig.axes
    assert len(hist.get_legend().get_texts()) == 5  # epochs 0, 750, 1500, 2250, 3000
    assert hist.get_legend().get_texts()[0].get_text().startswith("epoch 0 ")
    median = curve.get_lines()[0].get_ydata()
    assert len(median) == 13 and median[0] > median[-1]
    two = plotting.plot_angle_histograms({"a": angles[0], "b": angles[3000]})  # named models: one panel
    assert len(two.axes) == 1 and len(two.axes[0].get_legend().get_texts()) == 2


def test_the_pendulum_animation_is_a_gif_that_survives_a_diverged_run(pendulum, tmp_path):
    from PIL import Image

    from rolnn.systems.pendulum.plots import animate_pendulum

    t = np.linspace(0.0, 1.0, 1001)
    q = np.stack([np.sin(t), 0.5 * np.cos(2 * t), 0.2 * t], axis=1)
    gif = animate_pendulum(pendulum, t, {"rolnn": q, "pd": np.empty((0, 3))}, reference=np.zeros_like(q),
                           tip_reference=pendulum.end_effector(q), fps=5, max_frames=5)
    path = plotting.save_animation(gif, "anim", directory=tmp_path)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 5
    assert plotting.saved_animation("anim") is not None and plotting.saved_animation("nothing") is None
    with pytest.raises(ValueError, match="bytes of a GIF"):
        plotting.save_animation(b"not a gif", "x", directory=tmp_path)


def test_the_recipe_study_median_uses_only_the_snapshots_every_seed_has():
    """Runs continued from a study task (snapshots at its quarters, then every 250 epochs) beside the committed run
    (0, 10, 100, 250, ...): the bold median line is drawn at the shared minutes only, never mixing epochs."""
    def pts(minutes: list[float], error: float) -> list:
        return [(m, {"gravity_acceleration_error": error, "gravity_cosine": 0.5, "angle_deg": 10.0}) for m in minutes]

    curves = {"recipe": {0: pts([0.0, 0.3, 2.6, 6.5, 13.1], 1.0), 1: pts([0.0, 1.5, 3.0, 6.5, 13.1], 0.5),
                         2: pts([0.0, 1.5, 3.0, 6.5, 13.1], 0.7)}}
    fig = pendulum_plots.plot_recipe_study(curves, title="the longer comparison")
    assert isinstance(fig, Figure) and "the longer comparison" in fig.texts[0].get_text()
    bold = [ln for ln in fig.axes[0].lines if ln.get_linewidth() == 2]
    assert len(bold) == 1
    np.testing.assert_allclose(bold[0].get_xdata(), [0.0, 6.5, 13.1])
    np.testing.assert_allclose(bold[0].get_ydata(), [70.0, 70.0, 70.0])


def test_the_loss_curves_show_the_input_effect_term_where_the_log_has_one():
    log = [{"epoch": e, "ae": 1.0, "lnn_latent": 0.1, "lnn_full": 0.5, "weight_decay": 0.0, "total": 1.6}
           for e in range(4)]
    assert len(plotting.plot_loss_curves(log).axes[0].lines) == 5
    effect = [{**e, "input_effect": 1.0 / (e["epoch"] + 1)} for e in log]
    lines = plotting.plot_loss_curves(effect).axes[0].lines
    assert len(lines) == 6 and "input-effect" in lines[-1].get_label()
    np.testing.assert_allclose(lines[-1].get_ydata(), [1.0, 0.5, 1 / 3, 0.25])
