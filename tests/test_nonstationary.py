"""The amplitude-modulated nonstationary model (gp.modulated, calibration.nonstationary, ``fit``).

Oracles: dense from-the-definition computations (the kernel ``s(x) s(x') rho`` formed at the
quadrature nodes, Eqs. 4-7 by explicit inverses), ``scipy.stats.multivariate_normal`` for the
likelihood, the stationary dense solver and likelihood for the ``1 x 1`` grid (themselves
checked against scikit-learn in tests/test_posterior.py and tests/test_fit.py), central
finite differences for the analytic gradient, and fields drawn from known statistics.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from fieldsense.calibration.likelihood import DenseLikelihood, group_repeats
from fieldsense.calibration.nonstationary import ModulatedLikelihood, compare
from fieldsense.cli.main import main
from fieldsense.config import ConfigError, from_mapping, load
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import make_model
from fieldsense.gp.dense import DensePosterior
from fieldsense.gp.fields import GridSampler
from fieldsense.gp.modulated import Amplitude, ModulatedPosterior
from fieldsense.gp.prior import prior_from_config
from fieldsense.sensing.readings import Readings
from fieldsense.sensing.sensors import Footprint

BOX = ((0.0, 0.0), (2.0, 2.0))


def _readings(seed: int, n: int = 24, q: int = 4) -> Readings:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.0, 2.0, (n, q, 2))
    w = rng.uniform(0.1, 1.0, (n, q))
    w /= w.sum(axis=1, keepdims=True)
    return Readings(Footprint(pts, w), np.full(n, 0.3), rng.normal(20.0, 2.0, n))


def _node_matrix(fp: Footprint) -> np.ndarray:
    """``W (n, n q)``: the readings as rows of weights over the stacked quadrature nodes."""
    n, q = fp.weights.shape
    w = np.zeros((n, n * q))
    for i in range(n):
        w[i, i * q : (i + 1) * q] = fp.weights[i]
    return w


def test_amplitude_is_bilinear_in_log_and_clamped() -> None:
    h = np.log([[1.0, 2.0, 4.0], [3.0, 5.0, 7.0]])  # (ky=2, kx=3)
    amp = Amplitude(*BOX, h)
    knots = np.array([[x, y] for y in (0.0, 2.0) for x in (0.0, 1.0, 2.0)])
    assert np.allclose(amp(knots), np.exp(h).ravel(), rtol=1e-14)  # exact at control points
    b = amp.basis(np.random.default_rng(0).uniform(-1.0, 3.0, (50, 2)))
    assert np.all(b >= 0)  # a partition of unity
    assert np.allclose(b.sum(axis=1), 1.0)
    # halfway between two knots along x: the mean of their logs (bilinear in h)
    assert amp.log(np.array([[0.5, 0.0]]))[0] == pytest.approx(0.5 * (h[0, 0] + h[0, 1]))
    # outside the box: the value at the nearest point of the box
    assert amp(np.array([[-5.0, 9.0]]))[0] == pytest.approx(3.0)
    assert amp.maximum == pytest.approx(7.0)
    with pytest.raises(ValueError, match="finite"):
        Amplitude(*BOX, np.array([[np.nan]]))


@pytest.mark.parametrize("mean_std", [0.0, 2.0, math.inf])
def test_posterior_equals_the_definition(mean_std: float) -> None:
    r = _readings(1)
    rng = np.random.default_rng(2)
    amp = Amplitude(*BOX, np.log(rng.uniform(0.5, 3.0, (3, 3))))
    post = ModulatedPosterior.prior("matern32", 0.5, amp, 0.01, 19.0, mean_std).condition(r)
    nodes = r.footprint.points.reshape(-1, 2)
    s = amp(nodes)
    rho = make_model("matern32", 1.0, 0.5)
    k = s[:, None] * s[None, :] * rho.matrix(nodes, nodes, nugget=False)
    w = _node_matrix(r.footprint)
    c = w @ k @ w.T + np.diag(r.noise_var + 0.01)
    ci = np.linalg.inv(c)
    xy = rng.uniform(0.0, 2.0, (9, 2))
    kx = amp(xy)[:, None] * (rho.matrix(xy, nodes) * s[None, :]) @ w.T
    one = np.ones(len(r))
    assert r.values is not None
    if mean_std == 0:
        mu, mean_var = 19.0, 0.0
    else:
        prior_prec = 0.0 if math.isinf(mean_std) else mean_std**-2
        prec = one @ ci @ one + prior_prec
        mu = float(one @ ci @ r.values + 19.0 * prior_prec) / float(prec)
        mean_var = 1.0 / float(prec)
    mean = mu + kx @ ci @ (r.values - mu)
    var = amp(xy) ** 2 - np.einsum("ij,jk,ik->i", kx, ci, kx) + (1 - kx @ ci @ one) ** 2 * mean_var
    est = post.predict_points(xy)
    assert np.allclose(est.mean, mean, atol=1e-10)
    assert np.allclose(est.std, np.sqrt(var), atol=1e-10)
    cov = post.covariance(r.footprint[:5])
    assert np.allclose(cov, (w @ k @ w.T - w @ k @ w.T @ ci @ w @ k @ w.T)[:5, :5], atol=1e-10)


def test_constant_amplitude_is_the_stationary_solver() -> None:
    r = _readings(3)
    amp = Amplitude.constant(4.0, *BOX)
    post = ModulatedPosterior.prior("gaussian", 0.6, amp, 0.0, 20.0, math.inf).condition(r)
    ref = DensePosterior(make_model("gaussian", 4.0, 0.6), 20.0, math.inf).condition(r)
    area = Area((2.0, 2.0), 0.1)
    a, b = post.predict(area), ref.predict(area)
    assert np.allclose(a.mean, b.mean, atol=1e-10)
    assert np.allclose(a.std, b.std, atol=1e-10)
    assert post.log_marginal_likelihood() == pytest.approx(ref.log_marginal_likelihood(), 1e-12)


@pytest.mark.parametrize("mean", [None, 19.5])
def test_likelihood_value_and_gradient(mean: float | None) -> None:
    data = group_repeats(_readings(4))
    lik = ModulatedLikelihood("matern52", data, *BOX, (2, 3), mean)
    x = np.concatenate([[math.log(0.4), math.log(0.2)], np.random.default_rng(5).normal(0, 0.4, 6)])
    e = lik(x)
    nodes = data.footprint.points.reshape(-1, 2)
    s = lik.amplitude(x)(nodes)
    k = s[:, None] * s[None, :] * make_model("matern52", 1.0, 0.4).matrix(nodes, nodes, False)
    w = _node_matrix(data.footprint)
    c = w @ k @ w.T + np.diag(0.2 * data.gamma)
    oracle = stats.multivariate_normal(np.full(len(data.values), e.mean), c).logpdf(data.values)
    assert e.value == pytest.approx(oracle, rel=1e-10)
    for i in range(x.size):
        step = np.zeros(x.size)
        step[i] = 1e-6
        fd = (lik(x + step).value - lik(x - step).value) / 2e-6
        assert e.grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-6)
    one = ModulatedLikelihood("matern52", data, *BOX, (1, 1), mean)
    dense = DenseLikelihood("matern52", data, mean)
    x1 = np.array([math.log(0.4), math.log(0.2), 0.5 * math.log(3.0)])
    assert one(x1).value == pytest.approx(dense(np.log([3.0, 0.4, 0.2])).value, rel=1e-12)


def _drawn(seed: int, amp: Amplitude | None, n: int = 250) -> tuple[Readings, Area]:
    """Point readings of a field ``mu + s(x) g(x)`` (``g`` of unit variance; s = 2 if None)."""
    area = Area((4.0, 4.0), 0.1)
    rng = np.random.default_rng(seed)
    g = GridSampler.build(make_model("matern52", 1.0, 0.8), area).sample(rng, 1, 0.0)[0]
    s = (amp(area.cells) if amp is not None else np.full(area.cells.shape[0], 2.0)).reshape(
        area.shape
    )
    field = 30.0 + s * g
    xy = rng.uniform(0.0, 4.0, (n, 2))
    ix = np.minimum((xy / 0.1).astype(int), 39)
    values = field[ix[:, 1], ix[:, 0]] + 0.3 * rng.standard_normal(n)
    return Readings(Footprint(xy[:, None, :], np.ones((n, 1))), np.full(n, 0.09), values), area


def test_bic_finds_an_amplitude_where_there_is_one_and_not_where_there_is_none() -> None:
    truth = Amplitude((0.0, 0.0), (4.0, 4.0), np.log([[0.3, 1.0], [1.0, 4.0]]))
    box = ((0.0, 0.0), (4.0, 4.0))
    r, _ = _drawn(11, truth)
    cmp = compare("matern52", group_repeats(r), *box, (2, 2), None, 0.09)
    assert cmp.delta_bic < 0  # the data say so
    h, se = cmp.nonstationary.x[2:], cmp.nonstationary.se[2:]
    z = (h - truth.log_values.ravel()) / se
    assert np.all(np.isfinite(se))
    assert np.max(np.abs(z)) < 3.5  # within its own errors
    for seed in (21, 22, 23):  # stationary fields: the extra parameters do not pay
        r, _ = _drawn(seed, None)
        assert compare("matern52", group_repeats(r), *box, (2, 2), None, 0.09).delta_bic > 0


def test_config_key_and_prior(tmp_path: Path) -> None:
    cfg = from_mapping({"field": {"amplitude": [[1.0, 2.0], [3.0, 4.0]], "mean_std": 1.0}})
    prior = prior_from_config(cfg)
    assert isinstance(prior, ModulatedPosterior)
    assert prior.amplitude.maximum == pytest.approx(4.0)
    with pytest.raises(ConfigError, match="spectral"):
        prior_from_config(cfg.with_values(solver={"method": "spectral"}))
    with pytest.raises(ConfigError, match="rectangular"):
        from_mapping({"field": {"amplitude": [[1.0, 2.0], [3.0]]}})
    with pytest.raises(ConfigError, match="> 0"):
        from_mapping({"field": {"amplitude": [[1.0, -2.0]]}})


def test_cli_fit_writes_the_amplitude(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = Amplitude((0.0, 0.0), (4.0, 4.0), np.log([[0.3, 1.0], [1.0, 4.0]]))
    r, _ = _drawn(11, truth, 100)  # 100 readings keep the stationary fit's profile quick
    xy = r.footprint.points[:, 0, :]
    assert r.values is not None
    rows = [
        f"{i * 0.1:g},{x:.6f},{y:.6f},1.0,{v:.6f}"
        for i, ((x, y), v) in enumerate(zip(xy, r.values, strict=True))
    ]
    csv = tmp_path / "r.csv"
    csv.write_text("t,x,y,z,value\n" + "\n".join(rows) + "\n", encoding="utf-8")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[sensor]\nkind = "point"\nnoise_std = 0.3\n[field]\nmean_std = inf\n')
    out = tmp_path / "model.toml"
    argv = ["fit", str(cfg), "--readings", str(csv), "--out", str(out), "--restarts", "1"]
    assert main([*argv, "--models", "matern52", "--nonstationary", "2", "2"]) == 0
    printed = capsys.readouterr().out
    assert "BIC prefers the amplitude model" in printed
    table = tomllib.loads(out.read_text(encoding="utf-8"))["field"]
    assert np.asarray(table["amplitude"]).shape == (2, 2)
    loaded = load(out)  # a valid configuration, whose prior is the nonstationary one
    assert isinstance(prior_from_config(loaded), ModulatedPosterior)
    assert main([*argv, "--nonstationary", "0", "2"]) == 2
    assert "--nonstationary" in capsys.readouterr().err
    # estimate with the written model: announced, and the std follows the amplitude
    model = tmp_path / "m2.toml"
    model.write_text(out.read_text(encoding="utf-8") + '[sensor]\nkind = "point"\n')
    nc = tmp_path / "map.nc"
    assert main(["estimate", str(model), "--readings", str(csv), "--out", str(nc)]) == 0
    assert "nonstationary amplitude on 2 x 2 control points" in capsys.readouterr().out
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(nc) as ds:
        std = ds["std"].values
    assert np.median(std[: std.shape[0] // 4, : std.shape[1] // 4]) < np.median(
        std[-std.shape[0] // 4 :, -std.shape[1] // 4 :]
    )  # the low-amplitude corner (0.3 degC) is surer than the high one (4 degC)


def test_placement_follows_the_amplitude() -> None:
    """The lattice shortcut computes the stationary kernel; a nonstationary prior must take
    its own covariance matrix, whose layout then equals a plain greedy on that matrix."""
    from fieldsense.geometry.poses import Poses
    from fieldsense.planning.placement import candidate_covariance, describe, place
    from fieldsense.sensing.readings import observe
    from fieldsense.sensing.sensors import PointSensor

    # not symmetric under x <-> y, so that no two candidates tie exactly
    amp = Amplitude((0.0, 0.0), (4.0, 4.0), np.log([[0.5, 1.5], [0.5, 6.0]]))
    prior = ModulatedPosterior.prior("gaussian", 0.6, amp)
    g = np.linspace(0.2, 3.8, 10)
    xy = np.array([(x, y) for y in g for x in g])
    poses = Poses.nadir(xy, 1.0)
    cand = observe(PointSensor(noise_std=0.5), poses)
    assert "nonstationary" in describe(prior, cand)
    got = place(prior, poses, cand, 4)
    # oracle: the plain greedy of Krause et al. (Eq. 6) on the prior's own matrix
    s = candidate_covariance(prior, cand)
    chosen: list[int] = []
    for _ in range(4):
        gains = []
        for y in range(len(xy)):
            if y in chosen:
                gains.append(-np.inf)
                continue
            rest = [j for j in range(len(xy)) if j != y and j not in chosen]

            def cond(idx: list[int], y: int = y) -> float:
                if not idx:
                    return float(s[y, y])
                k = s[np.ix_(idx, idx)]
                return float(s[y, y] - s[y, idx] @ np.linalg.solve(k, s[idx, y]))

            gains.append(0.5 * np.log(cond(chosen) / cond(rest)))
        chosen.append(int(np.argmax(gains)))
    assert list(got.indices) == chosen
    assert np.all(xy[chosen].mean(axis=0) > 2.0)  # drawn to the high-amplitude corner
