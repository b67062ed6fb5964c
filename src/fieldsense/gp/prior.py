"""Building the prior GP from a configuration: the model, the mean and the solver.

``solver.method = "auto"`` takes the spectral solver when a basis within
``solver.tolerance`` of the sill fits in ``solver.max_modes`` modes over the extent, and the
nearest-neighbour (local) solver otherwise (rough kernels: exponential, spherical, Matérn
3/2, and Matérn 5/2 at tight tolerances; see ``docs/solver.md``). :func:`describe` is the
line the commands print before the work: the solver and its accuracy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fieldsense.config import Config, ConfigError
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import CovarianceModel, make_model
from fieldsense.gp.dense import DensePosterior
from fieldsense.gp.local import LocalPosterior
from fieldsense.gp.modulated import Amplitude, ModulatedPosterior
from fieldsense.gp.posterior import Posterior
from fieldsense.gp.spectral import SpectralBasis, SpectralPosterior
from fieldsense.sensing.sensors import InfraredSensor, PointSensor, Sensor


def model_from_config(cfg: Config) -> CovarianceModel:
    """The covariance model of the ``[field]`` table."""
    f = cfg.field
    return make_model(f.model, f.sill, f.range, f.nugget)


def sensor_from_config(cfg: Config) -> Sensor:
    """The sensor of the ``[sensor]`` table (also used by static nodes)."""
    s = cfg.sensor
    if s.kind == "point":
        return PointSensor(noise_std=s.noise_std)
    return InfraredSensor(s.fov_deg, s.sigma_deg, s.noise_std, *s.quadrature)


def area_from_config(cfg: Config) -> Area:
    """The area and grid of the ``[area]`` table."""
    a = cfg.area
    return Area(a.size, a.resolution, a.flight_region)


def planning_extent(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """Corners (m) of the ground any planned reading can see: the area plus a footprint."""
    sensor = sensor_from_config(cfg)
    pad = (
        max(
            sensor.footprint_radius(cfg.platform.height), sensor.footprint_radius(cfg.static.height)
        )
        + 1e-6
    )
    return np.array([-pad, -pad]), np.asarray(cfg.area.size, dtype=float) + pad


def make_prior(
    model: CovarianceModel,
    lower: ArrayLike,
    upper: ArrayLike,
    *,
    mean: float = 0.0,
    mean_std: float = 0.0,
    method: str = "auto",
    tolerance: float = 1e-6,
    max_modes: int = 4096,
    neighbours: int = 256,
) -> Posterior:
    """The prior GP over the rectangle ``[lower, upper]`` (m) with the chosen solver;
    ``mean_std`` is the prior std of the constant ``mean`` (degC; 0 known, ``inf`` GLS)."""
    if method == "dense":
        return DensePosterior(model, mean, mean_std)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)

    def local() -> Posterior:
        return LocalPosterior.prior(
            model, lo, hi, neighbours=neighbours, mean=mean, mean_std=mean_std
        )

    if method == "local":
        return local()
    numerical = type(model).spectral_density is CovarianceModel.spectral_density
    if method == "auto" and numerical:
        # no closed-form spectrum (spherical): trying a basis costs thousands of numerical
        # Hankel integrals (minutes), so auto goes to the local solver directly
        return local()
    basis = SpectralBasis.fit(
        model, np.asarray(lower, float), np.asarray(upper, float), tolerance, max_modes
    )
    if basis is None:
        if method == "spectral":
            raise ConfigError(
                f"config [solver].method: 'spectral' needs more than {max_modes} modes for the "
                f"{model.name} model at tolerance {tolerance}; use 'local', 'dense' or 'auto', "
                f"or raise [solver].tolerance or max_modes"
            )
        return local()
    return SpectralPosterior.prior(model, basis, mean, mean_std)


def prior_from_config(
    cfg: Config, lower: ArrayLike | None = None, upper: ArrayLike | None = None
) -> Posterior:
    """The prior of ``cfg`` over ``[lower, upper]`` (default: :func:`planning_extent`)."""
    if lower is None or upper is None:
        lower, upper = planning_extent(cfg)
    f, s = cfg.field, cfg.solver
    if f.amplitude:
        return modulated_prior(cfg)
    return make_prior(
        model_from_config(cfg),
        lower,
        upper,
        mean=f.mean,
        mean_std=f.mean_std,
        method=s.method,
        tolerance=s.tolerance,
        max_modes=s.max_modes,
        neighbours=s.neighbours,
    )


def amplitude_from_config(cfg: Config) -> Amplitude | None:
    """The ``[field] amplitude`` surface over the area, or None for a stationary field."""
    if not cfg.field.amplitude:
        return None
    values = np.log(np.asarray(cfg.field.amplitude, dtype=float))
    return Amplitude((0.0, 0.0), (float(cfg.area.size[0]), float(cfg.area.size[1])), values)


def modulated_prior(cfg: Config) -> ModulatedPosterior:
    """The nonstationary prior of ``[field] amplitude`` (exact, dense; the sill is unused)."""
    amp = amplitude_from_config(cfg)
    if amp is None:
        raise ValueError("[field] amplitude is empty: the field is stationary")
    if cfg.solver.method in ("spectral", "local"):
        raise ConfigError(
            f"config [solver].method: {cfg.solver.method!r} serves stationary fields only; "
            "[field] amplitude needs 'dense' or 'auto'"
        )
    f = cfg.field
    return ModulatedPosterior.prior(f.model, f.range, amp, f.nugget, f.mean, f.mean_std)


def describe(post: Posterior) -> str:
    """One line naming the solver of ``post`` and its accuracy, printed before the work."""
    if isinstance(post, LocalPosterior):
        return post.describe()
    if isinstance(post, ModulatedPosterior):
        ky, kx = post.amplitude.shape
        return (
            f"solver: dense ({post.model.name}) with a nonstationary amplitude on {ky} x {kx} "
            "control points ([field] amplitude), exact (docs/design.md)"
        )
    if isinstance(post, SpectralPosterior):
        b = post.basis
        return (
            f"solver: spectral ({post.model.name}), {b.modes[0]} x {b.modes[1]} modes, "
            f"measured kernel error {b.kernel_error:.1e} of the sill (docs/solver.md)"
        )
    if isinstance(post, DensePosterior):
        return post.describe()
    return f"solver: dense ({post.model.name}), exact (docs/solver.md)"
