"""Information-theoretic scores of a feature matcher (paper section 5.1, Table 1).

Every ordered pair (a, b) of an n x n illumination grid (n = 25 in the paper) is
one use of a binary channel: a match is a success (Z = 1) with probability
``p = TP / (TP + FP)``, estimated from the counts summed over all viewpoints.
S = 1 when both images share the illumination (the diagonal).

- ``H_conf``: the mean over the n*n pairs of the binary entropy of p (bits).
- ``I(S;Z)``: H(Z) - H(Z|S), with P(S = 1) = n / n^2 from the pair counts and
  P(Z = 1 | S) the mean p over the pairs of that group (bits, at most 1).
- ``IG/t``: (1 - H_conf) / mean matching time (bits per second).

Pairs with no matches at all (TP + FP = 0) get p = 0.5, the estimate of a
uniform prior with no evidence (the mean of Beta(1 + TP, 1 + FP) at zero
counts): the pair carries one full bit of uncertainty and no information.
Excluding such pairs, or calling them p = 0 (entropy 0), would make a matcher
that returns nothing on hard pairs look *confident*; counting them as maximally
uncertain charges it for the failure. The count of such pairs is reported.
"""

from __future__ import annotations

from typing import Any

import numpy as np

EMPTY_PAIR_P = 0.5


def binary_entropy(p: Any) -> np.ndarray:
    """Entropy of Bernoulli(p) in bits, elementwise; 0 at p = 0 and p = 1."""
    p = np.asarray(p, dtype=np.float64)
    if not np.all(np.isfinite(p)) or np.any((p < 0.0) | (p > 1.0)):
        raise ValueError(f"binary_entropy: probabilities must lie in [0, 1], got {p}")
    h = np.zeros_like(p)
    inside = (p > 0.0) & (p < 1.0)
    q = p[inside]
    h[inside] = -(q * np.log2(q) + (1.0 - q) * np.log2(1.0 - q))
    return h


def _counts(tp: Any, fp: Any) -> tuple[np.ndarray, np.ndarray]:
    tp = np.asarray(tp, dtype=np.float64)
    fp = np.asarray(fp, dtype=np.float64)
    if tp.ndim != 2 or tp.shape[0] != tp.shape[1] or tp.shape[0] < 2:
        raise ValueError(f"TP counts must be a square (n, n) matrix with n >= 2, got {tp.shape}")
    if fp.shape != tp.shape:
        raise ValueError(f"FP counts must have the TP shape {tp.shape}, got {fp.shape}")
    for name, m in (("TP", tp), ("FP", fp)):
        if not np.all(np.isfinite(m)) or np.any(m < 0):
            raise ValueError(f"{name} counts must be finite and >= 0")
    return tp, fp


def success_probability(tp: Any, fp: Any) -> np.ndarray:
    """Per-pair p = TP / (TP + FP); pairs without matches get :data:`EMPTY_PAIR_P`."""
    tp, fp = _counts(tp, fp)
    total = tp + fp
    p = np.full(tp.shape, EMPTY_PAIR_P)
    np.divide(tp, total, out=p, where=total > 0)
    return p


def confidence_entropy(tp: Any, fp: Any) -> float:
    """H_conf: mean binary entropy (bits) of p = TP/(TP+FP) over all n*n pairs."""
    return float(binary_entropy(success_probability(tp, fp)).mean())


def mutual_information_same_illumination(tp: Any, fp: Any) -> float:
    """I(S;Z) in bits between S = same illumination (diagonal) and the match outcome Z.

    P(S = 1) = n / n^2 (the share of diagonal pairs), P(Z = 1 | S = s) = mean p over
    the pairs of group s, P(Z = 1) = sum_s P(s) P(Z = 1 | s); I = H(Z) - H(Z | S).
    """
    p = success_probability(tp, fp)
    diag = np.eye(len(p), dtype=bool)
    p_s1 = diag.sum() / diag.size
    pz_s1 = p[diag].mean()
    pz_s0 = p[~diag].mean()
    pz = p_s1 * pz_s1 + (1.0 - p_s1) * pz_s0
    h_z = binary_entropy(pz)
    h_z_given_s = p_s1 * binary_entropy(pz_s1) + (1.0 - p_s1) * binary_entropy(pz_s0)
    # Clip the rounding residue: mutual information is never negative.
    return float(max(h_z - h_z_given_s, 0.0))


def information_gain_rate(h_conf: float, mean_time_s: float) -> float:
    """IG/t = (1 - H_conf) / mean time, in bits per second."""
    if not np.isfinite(mean_time_s) or mean_time_s <= 0:
        raise ValueError(f"information_gain_rate: mean time must be > 0 s, got {mean_time_s}")
    return float((1.0 - h_conf) / mean_time_s)


def table1_scores(tp: Any, fp: Any, times_s: Any) -> dict[str, Any]:
    """All Table 1 scores of one algorithm from its summed TP/FP matrices and times.

    ``times_s`` holds every measured per-pair time (any shape; flattened, as in the
    paper). Returns H_conf, I_SZ, IG_per_s, mean_time_s, total tp and fp counts and
    the number of pairs that had no match at all (``empty_pairs``).
    """
    tp_m, fp_m = _counts(tp, fp)
    times = np.asarray(times_s, dtype=np.float64).ravel()
    if times.size == 0 or not np.all(np.isfinite(times)) or np.any(times < 0):
        raise ValueError("table1_scores: times_s must be a non-empty set of finite times >= 0")
    h_conf = confidence_entropy(tp_m, fp_m)
    mean_time = float(times.mean())
    return {
        "H_conf": h_conf,
        "I_SZ": mutual_information_same_illumination(tp_m, fp_m),
        "IG_per_s": information_gain_rate(h_conf, mean_time),
        "mean_time_s": mean_time,
        "tp": int(tp_m.sum()),
        "fp": int(fp_m.sum()),
        "empty_pairs": int(((tp_m + fp_m) == 0).sum()),
    }
