import numpy as np
import pytest

from hjepa_core.scaling import EQ15_FACTORS, EQ15_TRANSFORM, power_law_sum, transform_target


def test_eq15_default_instance():
    assert EQ15_FACTORS == ("P", "D", "L")
    assert EQ15_TRANSFORM == "1-x"
    np.testing.assert_allclose(transform_target(np.array([0.2, 0.9]), EQ15_TRANSFORM), [0.8, 0.1])


def test_power_law_sum_matches_the_formula():
    x = np.array([[1e6, 1e4, 1.0], [1e8, 2e5, 2.0]])
    a, alpha = np.array([10.0, 2.0, 0.3]), np.array([0.3, 0.25, 1.0])
    expected = [0.05 + 10 * 1e6**-0.3 + 2 * 1e4**-0.25 + 0.3, 0.05 + 10 * 1e8**-0.3 + 2 * 2e5**-0.25 + 0.15]
    np.testing.assert_allclose(power_law_sum(x, 0.05, a, alpha), expected)


def test_power_law_sum_broadcasts_over_parameter_batches():
    x = np.array([[2.0, 3.0], [4.0, 5.0], [6.0, 7.0]])
    eps = np.array([0.0, 0.1])
    a = np.array([[1.0, 2.0], [0.5, 0.0]])
    alpha = np.array([[1.0, 0.5], [2.0, 1.0]])
    batched = power_law_sum(x, eps, a, alpha)
    assert batched.shape == (2, 3)
    for b in range(2):
        np.testing.assert_allclose(batched[b], power_law_sum(x, eps[b], a[b], alpha[b]))


def test_unknown_transform_is_named():
    with pytest.raises(ValueError, match="transform"):
        transform_target(np.ones(3), "log")
