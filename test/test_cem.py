"""Tests for the generic CEM-MD core (tocsd_ros.core.cem)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tocsd_ros.core.cem import CemMD, CemParameters, Population

# Tiny hand-computed case: D=2, C=3, N=4, M=2, mu_0=[0, 1], sigma_0=1.
# Fitness [1, 2, 0, 2] -> elites (stable tie-break) are members 1 and 3.
TINY_CONT = np.array([[1.0, 1.0], [3.0, 2.0], [0.0, 0.0], [5.0, 5.0]])
TINY_DISC = np.array([[0, 2], [1, 2], [2, 0], [1, 0]])
TINY_FIT = np.array([1.0, 2.0, 0.0, 2.0])


def tiny(**overrides: object) -> CemMD:
    kwargs: dict[str, object] = dict(
        n_categories=3, population_size=4, elites=2, initial_mean=[0.0, 1.0], initial_sigma=1.0,
        min_prob=0.0,
    )
    kwargs.update(overrides)
    return CemMD(CemParameters(**kwargs), n_vars=2, rng=np.random.default_rng(0))  # type: ignore[arg-type]


def tell_tiny(cem: CemMD) -> np.ndarray:
    return cem.tell(Population(discrete=TINY_DISC, continuous=TINY_CONT), TINY_FIT)


def test_paper_variance_update_uses_old_mean() -> None:
    cem = tiny(variance_update="paper")
    elites = tell_tiny(cem)
    np.testing.assert_array_equal(elites, [1, 3])
    np.testing.assert_allclose(cem.mean, [4.0, 3.5])
    # sigma^2 = mean((elite - mu_old)^2): dim0 (9 + 25)/2, dim1 (1 + 16)/2
    np.testing.assert_allclose(cem.sigma, [math.sqrt(17.0), math.sqrt(8.5)])
    assert cem.iteration == 1


def test_elite_std_variance_update_uses_new_mean() -> None:
    cem = tiny(variance_update="elite_std")
    tell_tiny(cem)
    np.testing.assert_allclose(cem.mean, [4.0, 3.5])
    np.testing.assert_allclose(cem.sigma, [1.0, 1.5])  # std of {3, 5} and {2, 5}


def test_probabilities_without_floor() -> None:
    cem = tiny(min_prob=0.0)
    tell_tiny(cem)
    np.testing.assert_allclose(cem.probabilities, [[0.0, 1.0, 0.0], [0.5, 0.0, 0.5]])


def test_probabilities_with_floor_and_renormalisation() -> None:
    cem = tiny(min_prob=0.1)
    tell_tiny(cem)
    expected = np.array([[0.1, 1.1, 0.1], [0.6, 0.1, 0.6]]) / 1.3
    np.testing.assert_allclose(cem.probabilities, expected)


def test_floor_skips_disallowed_categories() -> None:
    cem = tiny(min_prob=0.1, allowed_categories=[[0, 1, 2], [0, 2]])
    np.testing.assert_allclose(cem.probabilities[1], [0.5, 0.0, 0.5])  # uniform over allowed
    tell_tiny(cem)
    np.testing.assert_allclose(cem.probabilities[1], [0.5, 0.0, 0.5])  # (0.6, 0, 0.6) / 1.2
    assert cem.probabilities[1, 1] == 0.0


def test_disallowed_categories_never_sampled() -> None:
    allowed = [[0, 4], [2], [1, 2, 3]]
    params = CemParameters(n_categories=5, population_size=200, elites=20, allowed_categories=allowed)
    cem = CemMD(params, n_vars=3, rng=np.random.default_rng(1))
    for _ in range(5):
        pop = cem.ask()
        for j, cats in enumerate(allowed):
            assert set(np.unique(pop.discrete[:, j])) <= set(cats)
        # Reward a disallowed-adjacent pattern; the update must still keep p = 0 where banned.
        cem.tell(pop, -pop.discrete.sum(axis=1).astype(float))
        for j, cats in enumerate(allowed):
            banned = np.setdiff1d(np.arange(5), cats)
            assert np.all(cem.probabilities[j, banned] == 0.0)
    # All allowed categories are reachable (the floor keeps them alive).
    pop = cem.ask()
    assert set(np.unique(pop.discrete[:, 0])) == {0, 4}


def test_tell_rejects_disallowed_category() -> None:
    cem = tiny(allowed_categories=[[0, 1, 2], [0, 2]])
    bad = TINY_DISC.copy()
    bad[0, 1] = 1
    with pytest.raises(ValueError, match="disallowed"):
        cem.tell(Population(discrete=bad, continuous=TINY_CONT), TINY_FIT)


def test_continuous_samples_are_clamped() -> None:
    params = CemParameters(
        n_categories=2, population_size=500, elites=10, initial_mean=[-1.1, 0.0],
        initial_sigma=5.0, lower=[-1.6, -0.1], upper=[-0.69, 0.1],
    )
    pop = CemMD(params, n_vars=2, rng=np.random.default_rng(2)).ask()
    assert pop.continuous.shape == (500, 2)
    assert np.all(pop.continuous >= [-1.6, -0.1]) and np.all(pop.continuous <= [-0.69, 0.1])
    # A wide sigma must actually hit both bounds (i.e. clamping, not rejection).
    assert np.any(pop.continuous[:, 0] == -1.6) and np.any(pop.continuous[:, 0] == -0.69)


@pytest.mark.parametrize("rule", ["paper", "elite_std"])
def test_sigma_floor(rule: str) -> None:
    cem = tiny(variance_update=rule, sigma_min=1e-3, initial_mean=[4.0, 3.5])
    cont = np.tile([4.0, 3.5], (4, 1))
    cem.tell(Population(discrete=TINY_DISC, continuous=cont), TINY_FIT)
    np.testing.assert_allclose(cem.sigma, [1e-3, 1e-3])


def test_fitness_nan_raises() -> None:
    cem = tiny()
    with pytest.raises(ValueError, match="NaN"):
        cem.tell(Population(TINY_DISC, TINY_CONT), np.array([1.0, np.nan, 0.0, 2.0]))


def test_minus_inf_fitness_is_allowed_and_never_elite() -> None:
    cem = tiny()
    elites = cem.tell(Population(TINY_DISC, TINY_CONT), np.array([-np.inf, 0.0, -np.inf, 1.0]))
    np.testing.assert_array_equal(elites, [3, 1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(elites=9), "elites"),
        (dict(population_size=0), "population_size"),
        (dict(lower=1.0, upper=0.0, initial_mean=0.5), "lower"),
        (dict(initial_mean=[0.0, np.nan]), "NaN"),
        (dict(initial_mean=[0.0, 1.0, 2.0]), "shape"),
        (dict(initial_mean=5.0, upper=1.0), "outside"),
        (dict(initial_sigma=-1.0), "initial_sigma"),
        (dict(min_prob=-0.1), "min_prob"),
        (dict(sigma_min=np.nan), "sigma_min"),
        (dict(variance_update="bogus"), "variance_update"),
        (dict(allowed_categories=[[0, 1]]), "one entry per variable"),
        (dict(allowed_categories=[[0, 3], [1]]), r"\[0, 3\)"),
        (dict(allowed_categories=[[], [1]]), "no allowed"),
    ],
)
def test_validation(kwargs: dict[str, object], match: str) -> None:
    base: dict[str, object] = dict(n_categories=3, population_size=8, elites=4)
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        CemMD(CemParameters(**base), n_vars=2, rng=np.random.default_rng(0))  # type: ignore[arg-type]


def test_tell_shape_validation() -> None:
    cem = tiny()
    with pytest.raises(ValueError, match="fitness"):
        cem.tell(Population(TINY_DISC, TINY_CONT), TINY_FIT[:3])
    with pytest.raises(ValueError, match="smaller than"):
        cem.tell(Population(TINY_DISC[:1], TINY_CONT[:1]), TINY_FIT[:1])
    with pytest.raises(ValueError, match="shape"):
        cem.tell(Population(TINY_DISC[:, :1], TINY_CONT), TINY_FIT)


def test_same_seed_same_samples_and_trajectory() -> None:
    params = CemParameters(n_categories=4, population_size=16, elites=4, initial_sigma=0.5)

    def run(seed: int) -> list[Population]:
        cem = CemMD(params, n_vars=5, rng=np.random.default_rng(seed))
        pops = []
        for _ in range(3):
            pop = cem.ask()
            pops.append(pop)
            cem.tell(pop, -np.abs(pop.continuous).sum(axis=1) - pop.discrete.sum(axis=1))
        return pops

    a, b, c = run(7), run(7), run(8)
    for pa, pb in zip(a, b):
        np.testing.assert_array_equal(pa.discrete, pb.discrete)
        np.testing.assert_array_equal(pa.continuous, pb.continuous)
    assert not np.array_equal(a[0].continuous, c[0].continuous)


def test_evaluation_order_does_not_change_update() -> None:
    # Scoring the members in a different order (e.g. parallel completion order) gives the
    # same fitness vector, hence the same update and the same next samples.
    params = CemParameters(n_categories=3, population_size=10, elites=3)
    cem1 = CemMD(params, n_vars=2, rng=np.random.default_rng(3))
    cem2 = CemMD(params, n_vars=2, rng=np.random.default_rng(3))
    pop1, pop2 = cem1.ask(), cem2.ask()
    fit1 = -np.sum(pop1.continuous**2, axis=1)
    fit2 = np.empty(10)
    for i in reversed(range(10)):
        fit2[i] = -np.sum(pop2.continuous[i] ** 2)
    cem1.tell(pop1, fit1)
    cem2.tell(pop2, fit2)
    np.testing.assert_array_equal(cem1.ask().continuous, cem2.ask().continuous)


@pytest.mark.parametrize("rule", ["paper", "elite_std"])
def test_finds_optimum_of_mixed_function(rule: str) -> None:
    # elite_std contracts sigma fast and can stall early on the -10 plateaus, hence the large
    # population (at N=60, M=10 it misses the optimum for ~half of the seeds; "paper" does not).
    c_target = np.array([0.5, -1.0, 1.5, -0.3])
    d_target = np.array([3, 0, 2, 1])
    lower, upper = -2.0, 2.0

    def fitness(pop: Population) -> np.ndarray:
        return -np.sum((pop.continuous - c_target) ** 2, axis=1) - 10.0 * np.sum(
            pop.discrete != d_target, axis=1
        )

    params = CemParameters(
        n_categories=4, population_size=200, elites=20, max_iterations=25,
        initial_mean=0.0, initial_sigma=1.0, lower=lower, upper=upper, variance_update=rule,
    )
    cem = CemMD(params, n_vars=4, rng=np.random.default_rng(42))
    best_fit, best_d, best_c = -np.inf, None, None
    while not cem.exhausted:
        pop = cem.ask()
        fit = fitness(pop)
        i = int(np.argmax(fit))
        if fit[i] > best_fit:
            best_fit, best_d, best_c = fit[i], pop.discrete[i], pop.continuous[i]
        cem.tell(pop, fit)
    assert cem.iteration == 25
    np.testing.assert_array_equal(best_d, d_target)
    np.testing.assert_allclose(best_c, c_target, atol=0.05)
    np.testing.assert_allclose(cem.mean, c_target, atol=0.05)
    assert np.all(np.argmax(cem.probabilities, axis=1) == d_target)


def test_state_round_trip() -> None:
    params = CemParameters(n_categories=3, population_size=6, elites=2, allowed_categories=[[0, 1], [2]])
    cem = CemMD(params, n_vars=2, rng=np.random.default_rng(5))
    pop = cem.ask()
    cem.tell(pop, pop.continuous.sum(axis=1))
    state = cem.state()
    clone = CemMD.from_state(params, state, np.random.default_rng(9))
    np.testing.assert_array_equal(clone.mean, cem.mean)
    np.testing.assert_array_equal(clone.sigma, cem.sigma)
    np.testing.assert_array_equal(clone.probabilities, cem.probabilities)
    assert clone.iteration == 1
    bad = dict(state, probabilities=[[0.5, 0.5, 0.0], [0.5, 0.0, 0.5]])
    with pytest.raises(ValueError, match="probabilities"):
        CemMD.from_state(params, bad, np.random.default_rng(9))
