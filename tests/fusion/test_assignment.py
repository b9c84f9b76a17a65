"""The compiled assignment (fusion.assignment) gives scipy's answers, ties included."""
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment as scipy_lsa

from fusion.assignment import linear_sum_assignment


def test_equals_scipy_on_random_and_tie_heavy_matrices():
    rng = np.random.default_rng(0)
    for trial in range(4000):
        n = int(rng.integers(1, 13))
        if trial % 3 == 0:  # small integers: many ties
            C = rng.integers(0, 4, (n, n)).astype(float)
        elif trial % 3 == 1:  # the gated matrices' shape: big entries, gate values, a zero block
            C = rng.uniform(0, 10, (n, n))
            C[rng.uniform(size=(n, n)) < 0.4] = 1e12
            C[rng.uniform(size=(n, n)) < 0.2] = 0.0
            C[rng.uniform(size=(n, n)) < 0.2] = 4.0
        else:
            C = rng.normal(0, 1e3, (n, n))
        r, c = linear_sum_assignment(C)
        r_s, c_s = scipy_lsa(C)
        np.testing.assert_array_equal(r, r_s)
        np.testing.assert_array_equal(c, c_s)


def test_bad_input_is_refused():
    assert linear_sum_assignment(np.zeros((0, 0)))[0].size == 0
    with pytest.raises(ValueError):
        linear_sum_assignment(np.zeros((2, 3)))
    with pytest.raises(ValueError):
        linear_sum_assignment(np.array([[0.0, np.inf], [1.0, 2.0]]))
