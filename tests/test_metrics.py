import numpy as np
import pytest

from cospeech.eval.metrics import jerk, mean_speed
from cospeech.errors import UserError


def test_jerk_on_known_cubic():
    t = np.arange(20, dtype=np.float64)
    a = np.array([0.5, -2.0, 1.0])
    x = np.outer(t ** 3, a) + np.outer(t ** 2, [1, 1, 1]) + 3.0  # Δ³ of t³ is 6; lower terms vanish
    assert jerk(x) == pytest.approx(6 * np.linalg.norm(a))


def test_jerk_constant_and_linear_is_zero():
    t = np.arange(10.0)
    assert jerk(np.outer(t, [1, 2])) == pytest.approx(0, abs=1e-12)


def test_speed_and_errors():
    x = np.outer(np.arange(5.0), [3, 4])
    assert mean_speed(x) == pytest.approx(5.0)
    with pytest.raises(UserError):
        jerk(np.zeros((3, 4)))
