"""Table 1 formulas (paper section 5.1) against hand-computed examples."""

from __future__ import annotations

import numpy as np
import pytest

from topnav.perception.infotheory import (
    binary_entropy,
    confidence_entropy,
    information_gain_rate,
    mutual_information_same_illumination,
    success_probability,
    table1_scores,
)

# A 2x2 grid worked out by hand (log2 0.75 = -0.415037, log2 0.25 = -2):
#   TP = [[3, 1],   FP = [[1, 1],   ->  p = [[0.75, 0.5],
#         [0, 0]]         [4, 0]]           [0.0,  0.5 (no matches: the uniform prior)]]
#   h(0.75) = 0.75 * 0.415037 + 0.25 * 2 = 0.811278; h(0.5) = 1; h(0) = 0
#   H_conf = (0.811278 + 1 + 0 + 1) / 4 = 0.702820
#   P(S=1) = 2/4; P(Z=1|S=1) = (0.75 + 0.5)/2 = 0.625; P(Z=1|S=0) = (0.5 + 0)/2 = 0.25
#   P(Z=1) = 0.5 * 0.625 + 0.5 * 0.25 = 0.4375
#   H(Z) = h(0.4375) = 0.4375 * 1.192645 + 0.5625 * 0.830075 = 0.988699
#   H(Z|S) = 0.5 * h(0.625) + 0.5 * h(0.25) = 0.5 * 0.954434 + 0.5 * 0.811278 = 0.882856
#   I(S;Z) = 0.988699 - 0.882856 = 0.105843
#   times 0.1 s and 0.3 s: mean 0.2 s; IG/t = (1 - 0.702820) / 0.2 = 1.485900
TP = np.array([[3, 1], [0, 0]])
FP = np.array([[1, 1], [4, 0]])


def test_binary_entropy_values():
    assert binary_entropy(0.0) == 0.0
    assert binary_entropy(1.0) == 0.0
    assert binary_entropy(0.5) == pytest.approx(1.0)
    np.testing.assert_allclose(binary_entropy([0.25, 0.75]), [0.811278, 0.811278], atol=1e-6)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        binary_entropy(1.5)
    with pytest.raises(ValueError):
        binary_entropy(np.nan)


def test_success_probability_empty_pair_is_uniform_prior():
    np.testing.assert_allclose(success_probability(TP, FP), [[0.75, 0.5], [0.0, 0.5]])


def test_hand_computed_2x2():
    assert confidence_entropy(TP, FP) == pytest.approx(0.702820, abs=1e-6)
    assert mutual_information_same_illumination(TP, FP) == pytest.approx(0.105843, abs=1e-6)
    scores = table1_scores(TP, FP, [0.1, 0.3])
    assert scores["H_conf"] == pytest.approx(0.702820, abs=1e-6)
    assert scores["I_SZ"] == pytest.approx(0.105843, abs=1e-6)
    assert scores["mean_time_s"] == pytest.approx(0.2)
    assert scores["IG_per_s"] == pytest.approx(1.485900, abs=1e-5)
    assert (scores["tp"], scores["fp"], scores["empty_pairs"]) == (4, 6, 1)


def test_25x25_extremes():
    n = 25
    eye = np.eye(n, dtype=int)
    # Perfect on the diagonal, always wrong off it: no uncertainty per pair, and Z
    # reveals S completely: I = H(Z) = h(1/25) = 0.242292 bits.
    tp, fp = 10 * eye, 10 * (1 - eye)
    assert confidence_entropy(tp, fp) == pytest.approx(0.0)
    assert mutual_information_same_illumination(tp, fp) == pytest.approx(0.242292, abs=1e-6)
    # Same p everywhere: Z says nothing about the illumination.
    tp, fp = np.full((n, n), 3), np.full((n, n), 1)
    assert mutual_information_same_illumination(tp, fp) == pytest.approx(0.0, abs=1e-12)
    assert confidence_entropy(tp, fp) == pytest.approx(0.811278, abs=1e-6)
    # A matcher that never matches learns nothing: one full bit per pair, IG/t = 0.
    zero = np.zeros((n, n))
    scores = table1_scores(zero, zero, np.full(n * n, 0.01))
    assert scores["H_conf"] == pytest.approx(1.0)
    assert scores["IG_per_s"] == pytest.approx(0.0)
    assert scores["empty_pairs"] == n * n


def test_information_gain_rate_and_errors():
    assert information_gain_rate(0.2, 0.1) == pytest.approx(8.0)
    with pytest.raises(ValueError, match="mean time"):
        information_gain_rate(0.2, 0.0)
    with pytest.raises(ValueError, match="square"):
        confidence_entropy(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="FP counts"):
        confidence_entropy(np.zeros((2, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="TP counts must be finite"):
        confidence_entropy(-np.ones((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="times_s"):
        table1_scores(TP, FP, [])
