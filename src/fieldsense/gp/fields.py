"""Random fields on the field grid, exact in distribution (DESIGN sections 3 and 8).

A :class:`GridSampler` draws Gaussian fields whose covariance between the cell centres of an
:class:`~fieldsense.geometry.Area` is the model's ``K(d)``: the smooth part ``sill rho(d / a)``
by circulant embedding (Dietrich & Newsam 1997, SIAM J. Sci. Comput. 18(4); Wood & Chan 1994,
J. Comput. Graph. Stat. 3(4)), plus an independent ``N(0, nugget)`` value per cell.

Circulant embedding. The ``(ny, nx)`` grid of spacing ``h`` is embedded in a periodic grid of
``(my, mx)`` cells, ``m >= 2 (n - 1)`` in each direction, on which the covariance of lag
``(ky, kx)`` is ``c[ky, kx] = sill rho(h |(min(ky, my - ky), min(kx, mx - kx))| / a)``. The
covariance of the periodic grid is the block-circulant matrix ``C = F* diag(lam) F / M``
with ``F`` the 2-D DFT, ``M = my mx`` and ``lam = fft2(c)`` (real: ``c`` is even). Its
restriction to the original grid is exactly ``sill rho`` at every pair of cells, because
every grid lag ``|k| <= n - 1 <= m / 2`` is represented without wrapping. A complex standard
normal ``W`` (independent real and imaginary parts, each ``N(0, 1)``) gives
``Y = F (sqrt(lam / M) W)`` with ``E[Y Y*] = 2 C`` and ``E[Y Y^T] = 0``, so ``Re Y`` and
``Im Y`` are two independent fields of covariance ``C``: one FFT per two fields.

Negative eigenvalues. If some ``lam < 0``, ``C`` is not a covariance; the sampler uses
``lam+ = max(lam, 0)``, whose circulant differs from ``C`` by ``F* diag(lam+ - lam) F / M``.
Each entry of that difference is a sum of ``M`` terms of modulus ``|lam_k-| / M``, so

    max_ij |C+_ij - C_ij| <= sum_k max(-lam_k, 0) / M.

The embedding is accepted when ``sum_k max(-lam_k, 0) <= 1e-7 sum_k lam_k``; since
``sum_k lam_k = trace C = M sill``, this bounds every covariance entry's change by
``1e-7 sill`` (ten times inside the promised ``1e-6 sill``). Otherwise the padding grows by
the factors in ``PADDING_FACTORS`` (up to ``8 x`` the minimal size in each direction); if
none passes, the sampler falls back to a dense eigendecomposition of the ``(ny nx)^2`` grid
covariance (grids of at most ``DENSE_LIMIT`` cells), whose clipping error is bounded by the
largest negative eigenvalue's modulus (rows of an orthogonal matrix have unit norm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import fft as sfft
from scipy import linalg

from fieldsense._typing import Array
from fieldsense.geometry.area import Area
from fieldsense.gp.covariance import CovarianceModel

NEGATIVE_MASS_TOL = 1e-7
"""Accepted ``sum(max(-lam, 0)) / sum(lam)`` of an embedding; bounds entry errors by it x sill."""
PADDING_FACTORS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
"""Embedding sizes tried, as multiples of the minimal ``2 (n - 1)`` in each direction."""
DENSE_LIMIT = 10_000
"""Largest number of grid cells for the dense eigendecomposition fallback."""
_CHUNK = 1 << 22  # complex entries per batch of FFTs (64 MiB)

Method = Literal["auto", "circulant", "dense"]


@dataclass(frozen=True, eq=False)
class GridSampler:
    """Sampler of random fields on an area's grid with a model's covariance.

    Build it once with :meth:`build` and draw as often as needed with :meth:`sample`.

    Attributes
    ----------
    model
        The covariance model; fields have covariance ``model(d)`` between cell centres.
    area
        The area whose grid (``area.shape == (ny, nx)``) the fields live on.
    method
        ``"circulant"`` (circulant embedding) or ``"dense"`` (eigendecomposition).
    eigenvalues
        Clipped (``>= 0``) eigenvalues of the smooth part's covariance, field unit^2:
        ``(my, mx)`` of the periodic embedding for ``"circulant"`` (``fft2`` order), or
        ``(ny nx,)`` of the grid covariance for ``"dense"``.
    eigenvectors
        ``(ny nx, ny nx)`` orthonormal eigenvectors (columns) for ``"dense"``; ``None`` for
        ``"circulant"`` (the basis is the DFT).
    max_covariance_error
        Proven bound on ``|Cov_ij - K(d_ij)|`` over all cell pairs due to clipping, in field
        unit^2 (see the module docstring); at most ``NEGATIVE_MASS_TOL * sill`` for
        ``"circulant"``.

    Examples
    --------
    >>> from fieldsense.gp.covariance import Gaussian
    >>> sampler = GridSampler.build(Gaussian(sill=36.0, range=0.646), Area())
    >>> sampler.method, sampler.embedding_shape
    ('circulant', (160, 160))
    >>> sampler.sample(np.random.default_rng(0), n=3, mean=30.0).shape
    (3, 80, 80)
    """

    model: CovarianceModel
    area: Area
    method: str
    eigenvalues: Array = field(repr=False)
    eigenvectors: Array | None = field(repr=False)
    max_covariance_error: float

    @classmethod
    def build(
        cls, model: CovarianceModel, area: Area, method: Method = "auto", max_padding: float = 8.0
    ) -> GridSampler:
        """Prepare the sampler of ``model`` on ``area``'s grid.

        Parameters
        ----------
        model
            Covariance model (sill in field unit^2, range in m).
        area
            Area whose cell centres the fields are drawn at.
        method
            ``"auto"``: circulant embedding, else the dense fallback; ``"circulant"``: raise
            if no padding up to ``max_padding`` passes; ``"dense"``: eigendecomposition only.
        max_padding
            Largest embedding size tried, as a multiple of the minimal ``2 (n - 1)``.

        Raises
        ------
        ValueError
            If the embedding fails and the dense fallback is not allowed or too large.
        """
        if method not in ("auto", "circulant", "dense"):
            raise ValueError(f"method must be 'auto', 'circulant' or 'dense', got {method!r}")
        if not max_padding >= 1.0:
            raise ValueError(
                f"max_padding must be >= 1 (times the minimal size), got {max_padding}"
            )
        ratio = math.inf
        if method != "dense":
            for factor in (f for f in PADDING_FACTORS if f <= max_padding):
                lam = _embedding_eigenvalues(model, area, factor)
                negative = float(np.maximum(-lam, 0.0).sum())
                ratio = negative / (lam.size * model.sill)  # sum(lam) = M sill
                if ratio <= NEGATIVE_MASS_TOL:
                    clipped = np.maximum(lam, 0.0)
                    return cls(model, area, "circulant", clipped, None, negative / lam.size)
            if method == "circulant":
                raise ValueError(
                    f"circulant embedding of {model} on the {area.shape} grid leaves negative "
                    f"eigenvalues of {ratio:.2g} of the total (> {NEGATIVE_MASS_TOL:g}) even at "
                    f"{max_padding:g}x padding; use method='auto' or 'dense'"
                )
        cells = area.shape[0] * area.shape[1]
        if cells > DENSE_LIMIT:
            reason = ""
            if method == "auto":
                reason = (
                    f"circulant embedding failed (negative eigenvalues {ratio:.2g} of the "
                    f"total at {max_padding:g}x padding) and "
                )
            raise ValueError(
                f"{reason}the dense method needs ny * nx <= {DENSE_LIMIT}, but the "
                f"{area.shape} grid has {cells} cells; coarsen the grid or shorten the range"
            )
        w, v = linalg.eigh(model.matrix(area.cells, nugget=False))
        error = max(float(-w.min()), 0.0)
        return cls(model, area, "dense", np.maximum(w, 0.0), v, error)

    @property
    def embedding_shape(self) -> tuple[int, int]:
        """``(my, mx)`` of the periodic embedding; the grid shape for ``"dense"``."""
        if self.eigenvectors is None:
            return (self.eigenvalues.shape[0], self.eigenvalues.shape[1])
        return self.area.shape

    def sample(self, rng: np.random.Generator, n: int = 1, mean: float = 0.0) -> Array:
        """Draw ``n`` independent fields.

        Parameters
        ----------
        rng
            Source of randomness; the same generator state gives the same fields.
        n
            Number of fields.
        mean
            Constant mean added to every cell, in field units (e.g. degC).

        Returns
        -------
        ndarray
            ``(n, ny, nx)`` fields in field units, indexed ``(field, y, x)`` like
            ``area.x``, ``area.y``, with covariance ``model(d)`` between cell centres
            (up to ``max_covariance_error``).
        """
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        if self.eigenvectors is None:
            out = self._sample_circulant(rng, n)
        else:
            xi = rng.standard_normal((n, self.eigenvalues.size))
            out = ((xi * np.sqrt(self.eigenvalues)) @ self.eigenvectors.T).reshape(
                (n, *self.area.shape)
            )
        if self.model.nugget > 0:
            out += math.sqrt(self.model.nugget) * rng.standard_normal(out.shape)
        out += mean
        return out

    def _sample_circulant(self, rng: np.random.Generator, n: int) -> Array:
        ny, nx = self.area.shape
        my, mx = self.eigenvalues.shape
        scale = np.sqrt(self.eigenvalues / (my * mx))
        pairs = (n + 1) // 2
        out = np.empty((2 * pairs, ny, nx))
        step = max(1, _CHUNK // (my * mx))
        for start in range(0, pairs, step):
            k = min(step, pairs - start)
            w = rng.standard_normal((k, my, mx, 2)).view(np.complex128)[..., 0]
            w *= scale
            # 2-D DFT, pruned: transform rows, keep the nx grid columns, then the columns
            z = sfft.fft(w, axis=-1, overwrite_x=True)[..., :nx]
            z = sfft.fft(z, axis=-2)[..., :ny, :]
            out[2 * start : 2 * (start + k) : 2] = z.real
            out[2 * start + 1 : 2 * (start + k) : 2] = z.imag
        return out[:n]


def sample_fields(
    model: CovarianceModel, area: Area, rng: np.random.Generator, n: int = 1, mean: float = 0.0
) -> Array:
    """Draw ``n`` fields ``(n, ny, nx)`` of ``model`` on ``area``'s grid (see :class:`GridSampler`).

    Build a :class:`GridSampler` instead when drawing repeatedly from the same model and area.
    """
    return GridSampler.build(model, area).sample(rng, n=n, mean=mean)


def _embedding_eigenvalues(model: CovarianceModel, area: Area, factor: float) -> Array:
    """Eigenvalues ``(my, mx)`` of the smooth covariance on the periodic embedding."""
    sizes = [sfft.next_fast_len(max(1, math.ceil(factor * 2 * (n - 1)))) for n in area.shape]
    ky, kx = (np.minimum(np.arange(m), m - np.arange(m)) for m in sizes)
    c = model.smooth_covariance(area.resolution * np.hypot(ky[:, None], kx[None, :]))
    return np.asarray(sfft.fft2(c).real, dtype=np.float64)
