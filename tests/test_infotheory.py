"""Table 1 formulas (paper section 5.1) against hand-computed examples."""

from __future__ import annotations

import numpy as np
import pytest

from topnav.infotheory import (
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


# ---------------------------------------------------------------- the Table 1 bench


def test_light_directions_cover_upper_hemisphere():
    from topnav.bench.features import light_directions

    d = light_directions(25)
    assert d.shape == (25, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.all(d[:, 2] > 0)
    # Uniform on the hemisphere: the mean direction is (0, 0, 1/2) for a uniform density.
    np.testing.assert_allclose(d.mean(axis=0), [0.0, 0.0, 0.5], atol=0.05)


@pytest.fixture(scope="module")
def lit_images():
    from topnav.bench.features import light_directions, render_grid
    from topnav.sim import make_env, plan_route

    with make_env("room") as env:
        pose = plan_route(env, env.routes["right-south"])[5][1]
    return render_grid([("room", [float(x) for x in pose])], light_directions(3), 0.3, 0.7)[0]


def test_count_pairs_on_renders(lit_images):
    from topnav.bench.features import count_pairs
    from topnav.features import make_backend

    tp, fp, extract_s, match_s = count_pairs(make_backend("orb"), lit_images, 10.0)
    assert tp.shape == fp.shape == match_s.shape == (3, 3) and extract_s.shape == (3,)
    # The same image matched with itself: every match is at the same pixel.
    assert np.all(np.diag(tp) > 50) and np.all(np.diag(fp) == 0)
    assert np.all(match_s > 0)


def test_lightglue_is_symmetric_so_the_bench_may_mirror_pairs(lit_images):
    from topnav.bench.features import SYMMETRIC, count_pairs
    from topnav.features import make_backend

    backend = make_backend("disk+lightglue", {"max_keypoints": 256})
    assert backend.name in SYMMETRIC
    a, b = (backend.extract(img) for img in lit_images[:2])
    ab, ba = backend.match(a, b), backend.match(b, a)
    assert len(ab) > 20
    assert set(zip(ab.idx_a.tolist(), ab.idx_b.tolist(), strict=True)) == set(
        zip(ba.idx_b.tolist(), ba.idx_a.tolist(), strict=True)
    )
    tp, fp, _, _ = count_pairs(backend, lit_images[:2], 10.0, symmetric=True)
    assert tp[0, 1] == tp[1, 0] and fp[0, 1] == fp[1, 0]


def test_bench_features_json(tmp_path, capsys):
    import json

    from topnav.bench import features as bench

    png = tmp_path / "t1.png"
    assert bench.main(["--json", "--viewpoints", "1", "--lights", "3", "--scenes", "room",
                       "--algorithms", "orb", "akaze", "--workers", "1",
                       "--png", str(png)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["algorithms"]) == {"orb", "akaze"}
    for scores in report["algorithms"].values():
        assert {"H_conf", "I_SZ", "IG_per_s", "mean_time_s", "tp", "fp"} <= set(scores)
        assert 0.0 <= scores["H_conf"] <= 1.0 and 0.0 <= scores["I_SZ"] <= 1.0
    assert png.stat().st_size > 1000
