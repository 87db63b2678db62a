import math

import pytest

from torchparam.stats import paired_difference, two_sided_t_p


@pytest.mark.parametrize("t", [0.0, 0.3, 1.0, 2.5, 12.0, -2.5])
def test_two_sided_t_p_equals_the_closed_forms_of_one_and_two_degrees_of_freedom(t):
    assert two_sided_t_p(t, 1) == pytest.approx(1 - 2 * math.atan(abs(t)) / math.pi, abs=1e-14)  # Cauchy
    assert two_sided_t_p(t, 2) == pytest.approx(1 - abs(t) / math.sqrt(2 + t * t), abs=1e-14)


def test_two_sided_t_p_matches_tables_and_limits():
    assert two_sided_t_p(2.262157, 9) == pytest.approx(0.05, abs=1e-6)  # the 97.5% quantile of t(9)
    assert two_sided_t_p(2.228139, 10) == pytest.approx(0.05, abs=1e-6)  # of t(10)
    assert two_sided_t_p(0.0, 5) == 1.0 and two_sided_t_p(math.inf, 5) == 0.0
    assert two_sided_t_p(1.959964, 5000) == pytest.approx(0.05, abs=1e-4)  # near the normal's


def test_two_sided_t_p_agrees_with_scipy_over_many_degrees_of_freedom():
    stats = pytest.importorskip("scipy.stats")
    for df in range(1, 40):
        for t in (0.1, 0.7, 1.5, 2.0, 3.3, 8.0):
            assert two_sided_t_p(t, df) == pytest.approx(2 * stats.t.sf(t, df), abs=1e-12)


@pytest.mark.parametrize("t, df, match", [(1.0, 0, "df: expected a positive integer, got 0"),
                                           (1.0, 2.0, "df: expected a positive integer, got 2.0"),
                                           (1.0, True, "df: expected a positive integer, got True"),
                                           (math.nan, 3, "t: expected a number, got nan")])
def test_two_sided_t_p_names_a_bad_argument(t, df, match):
    with pytest.raises(ValueError, match=match):
        two_sided_t_p(t, df)


def test_paired_difference_without_spread_has_no_test_and_blocks_of_other_sizes_do_not_pair():
    one = paired_difference([0.5], [0.7])
    assert one["differences"] == [0.2] and one["ahead"] == 1 and one["se"] is one["t"] is one["p"] is None
    same = paired_difference([0.1, 0.2], [0.2, 0.3])  # every pair 0.1 apart: sd 0
    assert same["mean"] == 0.1 and same["se"] is None
    three = paired_difference([0.0, 0.0, 0.0], [0.1, 0.1, 0.1])  # the mean of three 0.1s is not 0.1 in floats
    assert three["se"] is three["t"] is three["p"] is None and three["ahead"] == 3
    worse = paired_difference([0.5, 0.6, 0.7, 0.8], [0.4, 0.6, 0.5, 0.9])
    assert (worse["ahead"], worse["behind"]) == (1, 2) and worse["mean"] == pytest.approx(-0.05)
    # differences -0.1, 0, -0.2, +0.1 about -0.05: squares 0.0025 + 0.0025 + 0.0225 + 0.0225 = 0.05 over 3
    se = (0.05 / 3) ** 0.5 / 2
    assert worse["se"] == pytest.approx(se) and worse["t"] == pytest.approx(-0.05 / se)
    assert worse["p"] == pytest.approx(two_sided_t_p(-0.05 / se, 3))  # n - 1 = 3 degrees of freedom
    with pytest.raises(ValueError, match="same number of runs .* got 2 and 3"):
        paired_difference([0.1, 0.2], [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="got 0 and 0"):
        paired_difference([], [])
