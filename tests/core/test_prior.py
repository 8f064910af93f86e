import numpy as np
import pytest

from sportreg.core.postures.body_tree import prior_log_density
from sportreg.core.postures.bp import BPParams
from sportreg.core.errors import ParameterError


def test_gaussian_and_cauchy_priors_agree_for_small_turns_and_part_for_large():
    prior = np.radians(10.0)
    small = np.radians([0.0, 0.5, 1.0])
    np.testing.assert_allclose(prior_log_density(small, prior, "cauchy"), prior_log_density(small, prior, "gaussian"),
                               atol=1e-4)
    # 50 deg at a 10 deg prior: u = 5.
    assert prior_log_density(np.radians(50.0), prior, "gaussian") == pytest.approx(-12.5)
    assert prior_log_density(np.radians(50.0), prior, "cauchy") == pytest.approx(-np.log(13.5))
    turns = np.radians(np.linspace(0.0, 90.0, 10))
    for shape in ("gaussian", "cauchy"):
        assert np.all(np.diff(prior_log_density(turns, prior, shape)) < 0)  # farther always costs more
    assert np.all(prior_log_density(turns[1:], prior, "cauchy") > prior_log_density(turns[1:], prior, "gaussian"))


def test_unknown_prior_shape_is_named():
    with pytest.raises(ParameterError, match="prior_shape"):
        BPParams(prior_shape="laplace")
