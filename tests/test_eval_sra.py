"""SRA (nearest cosine prototype), owner rate, chance, derangements, mean ± s.d. (cospeech.eval.sra)."""

import math

import numpy as np
import pytest

from cospeech.errors import UserError
from cospeech.eval.sra import assign, chance, derangement, mean_sd, prototype, prototypes, rate, sra


def test_prototype_is_the_normalised_mean_of_unit_embeddings():
    e = np.array([[2.0, 0.0], [0.0, 5.0]])  # rows are normalised first: mean of (1,0) and (0,1)
    assert np.allclose(prototype(e), [math.sqrt(0.5), math.sqrt(0.5)])
    with pytest.raises(UserError):
        prototype(np.zeros((0, 3)))
    with pytest.raises(UserError):
        prototypes([np.ones((2, 3))])  # one candidate is no choice


def test_known_answer_on_constructed_embeddings():
    # three candidates on the axes; judged windows placed by hand
    protos = prototypes([np.array([[1.0, 0, 0], [0.9, 0.1, 0]]), np.array([[0, 1.0, 0]]), np.array([[0, 0, 3.0]])])
    x = np.array([[1, 0.2, 0], [0.1, 1, 0], [0, 0.3, 0.2], [0, 0.1, 1], [5, 0, 0.1]])
    assert assign(x, protos).tolist() == [0, 1, 1, 2, 0]
    target = np.array([0, 1, 2, 2, 1])
    assert sra(x, protos, target)["sra"] == pytest.approx(3 / 5)
    out = sra(x, protos, target, owner=np.array([1, 2, 1, 0, 0]))
    assert out == {"sra": pytest.approx(3 / 5), "owner": pytest.approx(2 / 5)}
    assert sra(x, protos, 0)["sra"] == pytest.approx(2 / 5)  # one target for all windows


def test_cosine_ignores_scale_and_rate_of_nothing_is_nan():
    protos = np.eye(2)
    assert assign(np.array([[100.0, 1.0], [0.01, 0.02]]), protos).tolist() == [0, 1]
    assert math.isnan(rate(np.zeros(0, np.int64), 0))
    with pytest.raises(UserError):
        assign(np.ones((2, 3)), np.eye(2))


def test_chance():
    assert chance(7) == pytest.approx(1 / 7) and chance(10) == 0.1
    with pytest.raises(UserError):
        chance(0)


@pytest.mark.parametrize("n", [2, 3, 7, 10, 25])
def test_derangement_has_no_fixed_points_and_is_deterministic(n):
    for seed in range(20):
        p = derangement(n, seed)
        assert sorted(p.tolist()) == list(range(n))
        assert not np.any(p == np.arange(n))
        assert np.array_equal(p, derangement(n, seed))
    assert len({tuple(derangement(n, s)) for s in range(20)}) > (1 if n > 3 else 0)


def test_derangement_needs_two_people():
    assert derangement(2).tolist() == [1, 0]
    with pytest.raises(UserError):
        derangement(1)


def test_mean_and_sample_sd():
    m, s = mean_sd([0.5, 0.7, 0.9])
    assert m == pytest.approx(0.7) and s == pytest.approx(0.2)  # ddof = 1
    m, s = mean_sd([0.4])
    assert m == 0.4 and math.isnan(s)
    assert all(math.isnan(v) for v in mean_sd([]))
    assert mean_sd([1.0, None, float("nan"), 3.0])[0] == 2.0
