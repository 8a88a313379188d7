"""Mixed-Distribution Cross-Entropy Method (CEM-MD, paper Alg. 1), numpy only.

A member has ``D`` variable pairs: a discrete one drawn from a per-variable categorical over
``C`` categories and a continuous one drawn from a diagonal Gaussian (clamped to its bounds).
The caller scores a population (higher is better) and the ``M`` best members (the elites)
re-fit both distributions independently.

Variance rules (``CemParameters.variance_update``):

- ``"paper"``: Alg. 1 line 10, ``sigma_{k+1}^2 = mean_elites (z - mu_k)^2`` around the *old*
  mean. It keeps the spread large while the mean is still moving.
- ``"elite_std"``: the population std of the elites around the *new* mean (the authors' code).
  It contracts faster.

Categorical rule: ``p = count / M`` (Alg. 1 line 12); with ``min_prob > 0`` the authors' floor
is added to every allowed category and ``p`` renormalised, so a category that dropped out of the
elites can come back. Disallowed categories always have probability 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np
import numpy.typing as npt

VarianceUpdate = Literal["paper", "elite_std"]
_VARIANCE_UPDATES: tuple[str, ...] = ("paper", "elite_std")

ArrayLike = float | Sequence[float] | npt.NDArray[np.floating]


@dataclass
class CemParameters:
    """CEM-MD settings. Per-variable fields accept a scalar (broadcast to all ``D``) or a
    length-``D`` array. Defaults are the paper's Table I (N=8, M=4, K=5, sigma_1=1)."""

    n_categories: int
    population_size: int = 8
    elites: int = 4
    max_iterations: int = 5
    initial_mean: ArrayLike = 0.0
    initial_sigma: ArrayLike = 1.0
    lower: ArrayLike = -np.inf
    upper: ArrayLike = np.inf
    # One array of allowed category indices per discrete variable; None = all allowed.
    allowed_categories: Sequence[Sequence[int] | npt.NDArray[np.integer]] | None = None
    min_prob: float = 0.05
    sigma_min: float = 1e-3
    variance_update: VarianceUpdate = "paper"

    def __post_init__(self) -> None:
        for name in ("n_categories", "population_size", "elites", "max_iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.elites > self.population_size:
            raise ValueError(
                f"elites ({self.elites}) must not exceed population_size ({self.population_size})"
            )
        if not np.isfinite(self.min_prob) or self.min_prob < 0.0:
            raise ValueError(f"min_prob must be finite and >= 0, got {self.min_prob!r}")
        if not np.isfinite(self.sigma_min) or self.sigma_min < 0.0:
            raise ValueError(f"sigma_min must be finite and >= 0, got {self.sigma_min!r}")
        if self.variance_update not in _VARIANCE_UPDATES:
            raise ValueError(
                f"variance_update must be one of {_VARIANCE_UPDATES}, got {self.variance_update!r}"
            )


@dataclass(frozen=True)
class Population:
    """``N`` members; row ``i`` of both arrays is member ``i``."""

    discrete: npt.NDArray[np.int64]  # (N, D) category indices
    continuous: npt.NDArray[np.float64]  # (N, D)

    def __len__(self) -> int:
        return int(self.discrete.shape[0])


def _per_variable(name: str, value: ArrayLike, n_vars: int) -> npt.NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n_vars, float(arr))
    if arr.shape != (n_vars,):
        raise ValueError(f"{name} must be a scalar or have shape ({n_vars},), got {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    return arr.copy()


def _allowed_mask(params: CemParameters, n_vars: int) -> npt.NDArray[np.bool_]:
    n_cat = params.n_categories
    if params.allowed_categories is None:
        return np.ones((n_vars, n_cat), dtype=bool)
    if len(params.allowed_categories) != n_vars:
        raise ValueError(
            f"allowed_categories needs one entry per variable ({n_vars}), "
            f"got {len(params.allowed_categories)}"
        )
    mask = np.zeros((n_vars, n_cat), dtype=bool)
    for j, cats in enumerate(params.allowed_categories):
        idx = np.asarray(cats)
        if idx.size == 0:
            raise ValueError(f"variable {j} has no allowed category")
        if idx.dtype.kind not in "iu" or idx.min() < 0 or idx.max() >= n_cat:
            raise ValueError(f"allowed_categories[{j}] must be integers in [0, {n_cat})")
        mask[j, idx] = True
    return mask


class CemMD:
    """CEM-MD state machine: ``ask()`` a population, score it, ``tell()`` the scores.

    All randomness comes from the given generator and is consumed only inside ``ask()``, in a
    fixed order (continuous block, then discrete block), so the samples depend on the seed only,
    never on how or in which order the caller evaluates them.
    """

    def __init__(self, params: CemParameters, n_vars: int, rng: np.random.Generator) -> None:
        if isinstance(n_vars, bool) or not isinstance(n_vars, (int, np.integer)) or n_vars < 1:
            raise ValueError(f"n_vars must be a positive integer, got {n_vars!r}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator")
        self._params = params
        self._n_vars = int(n_vars)
        self._rng = rng
        self._lower = _per_variable("lower", params.lower, self._n_vars)
        self._upper = _per_variable("upper", params.upper, self._n_vars)
        if np.any(self._lower > self._upper):
            raise ValueError("lower bound exceeds upper bound for some variable")
        mean = _per_variable("initial_mean", params.initial_mean, self._n_vars)
        if not np.isfinite(mean).all():
            raise ValueError("initial_mean must be finite")
        if np.any(mean < self._lower) or np.any(mean > self._upper):
            raise ValueError("initial_mean lies outside [lower, upper]")
        sigma = _per_variable("initial_sigma", params.initial_sigma, self._n_vars)
        if not np.isfinite(sigma).all() or np.any(sigma < 0.0):
            raise ValueError("initial_sigma must be finite and >= 0")
        self._mask = _allowed_mask(params, self._n_vars)
        self._mean = mean
        self._sigma = np.maximum(sigma, params.sigma_min)
        # p_1 uniform over the allowed categories.
        self._probs = self._mask / self._mask.sum(axis=1, keepdims=True)
        self._iteration = 0

    # -- read-only views -------------------------------------------------------------------
    @property
    def params(self) -> CemParameters:
        return self._params

    @property
    def n_vars(self) -> int:
        return self._n_vars

    @property
    def mean(self) -> npt.NDArray[np.float64]:
        return self._mean.copy()

    @property
    def sigma(self) -> npt.NDArray[np.float64]:
        return self._sigma.copy()

    @property
    def probabilities(self) -> npt.NDArray[np.float64]:
        """(D, C) categorical probabilities; rows sum to 1."""
        return self._probs.copy()

    @property
    def iteration(self) -> int:
        """Number of completed ``tell()`` updates."""
        return self._iteration

    @property
    def exhausted(self) -> bool:
        """True once ``max_iterations`` updates have been made."""
        return self._iteration >= self._params.max_iterations

    # -- algorithm -------------------------------------------------------------------------
    def ask(self) -> Population:
        """Sample ``population_size`` members from the current distributions."""
        n, d = self._params.population_size, self._n_vars
        continuous = self._rng.normal(self._mean, self._sigma, size=(n, d))
        np.clip(continuous, self._lower, self._upper, out=continuous)
        # Inverse-CDF sampling per variable: index of the first cumulative prob above u.
        # Zero-probability categories have a flat CDF step and so can never be picked.
        u = self._rng.random((n, d))
        cdf = np.cumsum(self._probs, axis=1)
        discrete = (u[:, :, None] >= cdf[None, :, :]).sum(axis=2)
        # Guard against u >= cdf[-1] when rounding leaves the last cumulative value below 1.
        last_allowed = self._params.n_categories - 1 - np.argmax(self._probs[:, ::-1] > 0, axis=1)
        discrete = np.minimum(discrete, last_allowed[None, :]).astype(np.int64)
        return Population(discrete=discrete, continuous=continuous)

    def sample_category(self, variable: int) -> int:
        """One draw of discrete variable ``variable`` from its current distribution (a member's phase
        drawn again, e.g. one whose stance the caller cannot use)."""
        return int(self._rng.choice(self._params.n_categories, p=self._probs[variable]))

    def tell(self, population: Population, fitness: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Update the distributions from scored members (higher fitness is better).

        Returns the indices of the elites, best first (ties broken by lower index).
        """
        discrete = np.asarray(population.discrete)
        continuous = np.asarray(population.continuous, dtype=np.float64)
        fit = np.asarray(fitness, dtype=np.float64)
        n = discrete.shape[0] if discrete.ndim == 2 else -1
        m = self._params.elites
        if discrete.shape != (n, self._n_vars) or continuous.shape != discrete.shape:
            raise ValueError(
                f"population arrays must both have shape (N, {self._n_vars}), got "
                f"{discrete.shape} and {continuous.shape}"
            )
        if fit.shape != (n,):
            raise ValueError(f"fitness must have shape ({n},), got {fit.shape}")
        if n < m:
            raise ValueError(f"population of {n} is smaller than the number of elites ({m})")
        if np.isnan(fit).any():
            raise ValueError("fitness contains NaN")
        if not np.isfinite(continuous).all():
            raise ValueError("continuous population contains NaN or inf")
        if discrete.dtype.kind not in "iu":
            raise ValueError("discrete population must be integer")
        if discrete.min() < 0 or discrete.max() >= self._params.n_categories:
            raise ValueError(f"discrete values must lie in [0, {self._params.n_categories})")
        if not self._mask[np.arange(self._n_vars)[None, :], discrete].all():
            raise ValueError("population contains a disallowed category")

        elite_idx = np.argsort(-fit, kind="stable")[:m]
        elite_c = continuous[elite_idx]
        elite_d = discrete[elite_idx]

        new_mean = elite_c.mean(axis=0)
        if self._params.variance_update == "paper":
            sigma = np.sqrt(np.mean((elite_c - self._mean) ** 2, axis=0))
        else:
            sigma = elite_c.std(axis=0)
        self._sigma = np.maximum(sigma, self._params.sigma_min)
        self._mean = new_mean

        counts = np.zeros_like(self._probs)
        for j in range(self._n_vars):
            counts[j] = np.bincount(elite_d[:, j], minlength=self._params.n_categories)
        probs = counts / m + self._params.min_prob * self._mask
        self._probs = probs / probs.sum(axis=1, keepdims=True)

        self._iteration += 1
        return elite_idx.astype(np.int64)

    # -- logging / resuming ----------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """JSON-friendly snapshot of the distributions (not the rng)."""
        return {
            "iteration": self._iteration,
            "mean": self._mean.tolist(),
            "sigma": self._sigma.tolist(),
            "probabilities": self._probs.tolist(),
        }

    @classmethod
    def from_state(
        cls, params: CemParameters, state: dict[str, Any], rng: np.random.Generator
    ) -> CemMD:
        """Rebuild an optimiser from ``state()``; sampling continues from ``rng``."""
        mean = np.asarray(state["mean"], dtype=np.float64)
        cem = cls(params, int(mean.shape[0]), rng)
        sigma = np.asarray(state["sigma"], dtype=np.float64)
        probs = np.asarray(state["probabilities"], dtype=np.float64)
        if sigma.shape != mean.shape or probs.shape != cem._probs.shape:
            raise ValueError("state arrays do not match the parameters")
        if np.any(probs[~cem._mask] != 0.0) or not np.allclose(probs.sum(axis=1), 1.0):
            raise ValueError("state probabilities are invalid for the allowed categories")
        cem._mean = mean
        cem._sigma = sigma
        cem._probs = probs
        cem._iteration = int(state["iteration"])
        return cem
