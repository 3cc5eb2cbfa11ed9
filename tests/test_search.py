"""The falsifiers' one search (filters.assurance.search): CEM per start, and its settings."""

from __future__ import annotations

import numpy as np
import pytest

from filters.assurance.search import CrossEntropySearch, SearchSettings, search_settings


def _uniform_round(samples: int, shape: tuple[int, ...], low: float, high: float):
    def first_round(rngs):
        return np.stack([rng.uniform(low, high, (samples, *shape)) for rng in rngs])

    return first_round


def _minimise(settings, indices, objective, shape, low=0.0, high=1.0):
    """Run the search over ``indices``' starts; ``objective(start, candidates)`` scores one start's (K, *shape)."""
    search = CrossEntropySearch(
        settings, settings.generators(indices), _uniform_round(settings.samples, shape, low, high), low, high
    )
    for _ in range(settings.rounds):
        candidates = search.ask()
        assert candidates.shape == (len(indices), settings.samples, *shape)
        assert np.all((candidates >= low) & (candidates <= high))
        scores = np.stack([objective(index, start) for index, start in zip(indices, candidates, strict=True)])
        search.tell(candidates, scores)
    return search


def _optimum(index: int) -> np.ndarray:
    """Start ``index``'s minimiser, inside [0, 1]²: a different one per start."""
    return np.array([0.2 + 0.15 * (index % 5), 0.8 - 0.1 * (index % 7)])


def _bowl(index: int, candidates: np.ndarray) -> np.ndarray:
    """A shifted quadratic bowl (K, 2) → (K,) with its minimum 0 at :func:`_optimum`."""
    return np.sum((candidates - _optimum(index)) ** 2, axis=1)


def test_cem_finds_each_starts_minimum_of_a_2d_bowl_within_a_hundredth():
    """Over 40 seeds these settings came within 0.0022 of every start's minimiser; 0.01 is asserted."""
    settings = SearchSettings(samples=32, rounds=10, elite_fraction=0.25, min_std=0.01, seed=3)
    indices = np.arange(6)
    search = _minimise(settings, indices, _bowl, (2,))
    optima = np.stack([_optimum(index) for index in indices])
    assert np.max(np.abs(search.best_candidate - optima)) < 0.01
    assert np.all(search.best_score < 2e-4)
    rescored = [_bowl(index, best[None])[0] for index, best in zip(indices, search.best_candidate, strict=True)]
    np.testing.assert_array_equal(search.best_score, rescored)  # the best candidate is the best score's
    assert np.all(np.diff(search.best_by_round, axis=0) <= 0)  # the best so far is kept
    # the refits beat random shooting with the same budget: 10 rounds of 32 uniform draws
    shooting = _minimise(SearchSettings(samples=32 * 10, rounds=1, seed=3), indices, _bowl, (2,))
    assert np.all(search.best_score < shooting.best_score)


def test_cem_finds_a_minimum_on_the_boxs_edge_exactly():
    """f(s) = s over [−1, 1]: the Gaussian clipped to the box draws s = −1 itself (for each of 200
    seeds tried, on each of the three starts)."""
    settings = SearchSettings(samples=16, rounds=8, min_elites=2, min_std=0.1, seed=0)
    search = _minimise(settings, [0, 1, 2], lambda index, candidates: candidates[:, 0], (1,), low=-1.0, high=1.0)
    np.testing.assert_array_equal(search.best_candidate, -np.ones((3, 1)))
    np.testing.assert_array_equal(search.best_score, [-1.0, -1.0, -1.0])


def test_a_starts_search_is_the_same_whatever_starts_share_its_batch():
    settings = SearchSettings(samples=6, rounds=4, seed=9)
    together = _minimise(settings, np.array([0, 4, 7]), _bowl, (2,))
    alone = _minimise(settings, np.array([7]), _bowl, (2,))
    np.testing.assert_array_equal(together.best_candidate[2], alone.best_candidate[0])
    np.testing.assert_array_equal(together.best_by_round[:, 2], alone.best_by_round[:, 0])
    other_seed = _minimise(SearchSettings(samples=6, rounds=4, seed=10), np.array([7]), _bowl, (2,))
    assert not np.array_equal(other_seed.best_candidate, alone.best_candidate)


def test_tell_reports_each_starts_best_and_whether_it_improved_and_refits_on_the_candidates_as_played():
    settings = SearchSettings(samples=4, rounds=2, elite_fraction=0.5, seed=0)
    first = np.array([[[0.1], [0.9], [0.5], [0.3]], [[0.2], [0.4], [0.6], [0.8]]])
    search = CrossEntropySearch(settings, settings.generators([0, 1]), lambda rngs: first.copy(), 0.0, 1.0)
    played = search.ask()
    played[0, 0] = 0.7  # the caller played another candidate than it was given
    best = search.tell(played, np.array([[3.0, 1.0, 2.0, 5.0], [4.0, 4.0, 0.5, 9.0]]))
    np.testing.assert_array_equal(best.index, [1, 2])
    np.testing.assert_array_equal(best.improved, [True, True])
    np.testing.assert_array_equal(search.elites[:, :, 0], [[0.9, 0.5], [0.6, 0.2]])  # the 2 lowest, stable on ties
    np.testing.assert_array_equal(search.best_candidate, [[0.9], [0.6]])
    second = search.ask()
    best = search.tell(second, np.array([[0.5, 9.0, 9.0, 9.0], [9.0, 9.0, 9.0, 9.0]]))
    np.testing.assert_array_equal(best.improved, [True, False])
    np.testing.assert_array_equal(search.best_score, [0.5, 0.5])
    np.testing.assert_array_equal(search.best_by_round, [[1.0, 0.5], [0.5, 0.5]])
    with pytest.raises(RuntimeError, match="2 rounds"):
        search.ask()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("samples", 0),
        ("samples", 2.0),
        ("rounds", 0),
        ("rounds", True),
        ("segments", -1),
        ("min_elites", 0),
        ("elite_fraction", 0.0),
        ("elite_fraction", 1.5),
        ("elite_fraction", "half"),
        ("min_std", -0.1),
        ("min_std", float("nan")),
        ("seed", -1),
        ("seed", 1.5),
    ],
)
def test_bad_settings_name_their_field(field, value):
    with pytest.raises(ValueError, match=field):
        SearchSettings(**{field: value})


def test_the_elite_count_and_the_settings_given_by_keyword():
    assert SearchSettings().elite_count == 4  # ⌈0.25 · 16⌉
    assert SearchSettings(samples=3, elite_fraction=0.1).elite_count == 1
    assert SearchSettings(samples=4, min_elites=2).elite_count == 2
    assert SearchSettings(samples=10, elite_fraction=1).elite_count == 10
    base = SearchSettings(samples=9, seed=4)
    assert search_settings(base, {}, "f") is base
    assert search_settings(None, {}, "f") == SearchSettings()
    assert search_settings(base, {"rounds": 5}, "f") == SearchSettings(samples=9, rounds=5, seed=4)
    assert search_settings(None, {"seed": 1}, "f", default=base) == SearchSettings(samples=9, seed=1)
    with pytest.warns(DeprecationWarning, match="f: iterations= is deprecated, pass rounds=") as caught:
        assert search_settings(None, {"iterations": 2}, "f", stacklevel=2).rounds == 2
    assert caught[0].filename == __file__
    with pytest.raises(TypeError, match="f\\(\\) got an unexpected keyword argument 'rouns'"):
        search_settings(None, {"rouns": 2}, "f")
    with pytest.raises(ValueError, match="rounds"):
        search_settings(base, {"rounds": 0}, "f")
