"""Chi-square quantiles (fusion.chi2) against scipy.special (an independent implementation)."""
import math

import numpy as np
import pytest
from scipy import special, stats

from fusion.chi2 import chi2_isf, chi2_sf


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 6, 7, 8, 12, 13, 40, 41, 160, 161, 480])
def test_quantile_and_survival_equal_scipy(dof):
    for alpha in (0.9, 0.5, 0.05, 1e-3, 1e-4, 1e-8):
        x = chi2_isf(alpha, dof)
        assert x == pytest.approx(special.chdtri(dof, alpha), rel=1e-11)
        assert chi2_sf(x, dof) == pytest.approx(alpha, rel=1e-9)
    for x in (1e-3, 0.5, float(dof), 3.0 * dof + 10.0):
        assert chi2_sf(x, dof) == pytest.approx(stats.chi2.sf(x, dof), rel=1e-10, abs=1e-300)


def test_bad_input_is_refused():
    with pytest.raises(ValueError):
        chi2_isf(0.0, 2)
    with pytest.raises(ValueError):
        chi2_isf(0.5, 0)
    with pytest.raises(ValueError):
        chi2_sf(1.0, 2.5)
    assert chi2_sf(0.0, 3) == 1.0 and math.isfinite(chi2_isf(1e-300, 2))
    assert np.isclose(chi2_isf(1e-300, 2), -2.0 * math.log(1e-300))  # k = 2: Q = exp(-x/2)
