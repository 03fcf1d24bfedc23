"""Embeddings (paper section 3.1): real EfficientNet-Lite0 weights, real pybullet renders."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from topnav.perception.embedding import (
    EMBEDDERS,
    EmbedderUnavailable,
    cosine_similarity,
    make_embedder,
)


@pytest.fixture(scope="module")
def embedder():
    import torch

    torch.set_num_threads(2)
    return make_embedder("efficientnet-lite0")


@pytest.fixture(scope="module")
def images():
    rng = np.random.default_rng(0)
    # Blocky random images (16 px cells): more like renders than per-pixel noise.
    small = rng.integers(0, 256, (4, 16, 16, 3), dtype=np.uint8)
    return np.repeat(np.repeat(small, 16, axis=1), 16, axis=2)


def test_identical_images_cosine_one_and_unit_rows(embedder, images):
    assert embedder.name == "efficientnet-lite0" and embedder.dim == 1280
    vecs = embedder.embed(images)
    assert vecs.shape == (4, 1280) and vecs.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(vecs, axis=1), 1.0, atol=1e-5)
    again = embedder.embed(images[1].copy())
    assert cosine_similarity(vecs[1], again[0]) == pytest.approx(1.0, abs=1e-5)
    assert cosine_similarity(vecs[0], vecs[2]) < 0.999


def test_batched_equals_single_and_list_input(embedder, images):
    batched = embedder.embed(images)
    singles = np.concatenate([embedder.embed(img) for img in images])
    np.testing.assert_allclose(batched, singles, atol=1e-5)
    np.testing.assert_allclose(embedder.embed(list(images)), batched, atol=1e-6)


def test_other_sizes_are_resized(embedder, images):
    import cv2

    small = cv2.resize(images[0], (128, 128), interpolation=cv2.INTER_AREA)
    vec = embedder.embed(small)
    assert vec.shape == (1, 1280)
    assert cosine_similarity(vec[0], embedder.embed(images[0])[0]) > 0.9


def test_bad_input_is_a_clear_error(embedder):
    with pytest.raises(ValueError, match="uint8"):
        embedder.embed(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(H,W,3\)"):
        embedder.embed(np.zeros((8, 8), np.uint8))
    with pytest.raises(ValueError, match="at least one"):
        embedder.embed([])
    with pytest.raises(ValueError, match="unknown embedder"):
        make_embedder("vgg16")


def test_weights_errors(tmp_path):
    with pytest.raises(EmbedderUnavailable, match="not found"):
        make_embedder("efficientnet-lite0", weights=str(tmp_path / "none.pth"))
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(EmbedderUnavailable, match="bad.pth"):
        make_embedder("efficientnet-lite0", weights=str(bad))
    assert "resnet50" in EMBEDDERS
    try:
        import torchvision  # noqa: F401
    except ImportError:
        with pytest.raises(EmbedderUnavailable, match="torchvision"):
            make_embedder("resnet50")


def test_lite0_never_imports_torchvision():
    code = (
        "import sys, numpy as np\n"
        "from topnav.perception.embedding import make_embedder\n"
        "make_embedder().embed(np.zeros((256, 256, 3), np.uint8))\n"
        "assert 'torchvision' not in sys.modules, 'torchvision imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_cosine_similarity_shapes():
    a = np.array([1.0, 0.0, 0.0])
    b = np.array([1.0, 1.0, 0.0])
    assert cosine_similarity(a, b) == pytest.approx(np.sqrt(0.5))
    assert isinstance(cosine_similarity(a, b), float)
    m = np.stack([a, b, -a])
    np.testing.assert_allclose(cosine_similarity(m, a), [1.0, np.sqrt(0.5), -1.0])
    np.testing.assert_allclose(cosine_similarity(a, m), [1.0, np.sqrt(0.5), -1.0])
    assert cosine_similarity(m, m[:2]).shape == (3, 2)
    assert cosine_similarity(np.zeros(3), a) == 0.0
    with pytest.raises(ValueError, match="dimensions differ"):
        cosine_similarity(a, np.ones(4))


@pytest.mark.parametrize("scene", ["apartment", "house"])
def test_adjacent_frame_beats_other_room_on_renders(embedder, scene):
    from topnav.bench.embedding import room_of
    from topnav.sim import make_env, plan_route

    rng = np.random.default_rng(0)
    with make_env(scene) as env:
        routes = [[pose for _, pose in plan_route(env, r)] for r in env.routes.values()]
        everywhere = [(p, room_of(env.spec, p[0], p[1])) for poses in routes for p in poses]
        pairs = [(poses[i], poses[i + 1]) for poses in routes for i in range(len(poses) - 1)
                 if room_of(env.spec, poses[i][0], poses[i][1]) is not None]
        picked = [pairs[k] for k in rng.choice(len(pairs), size=30, replace=False)]
        frames = []
        for here, step in picked:
            room = room_of(env.spec, here[0], here[1])
            others = [p for p, r in everywhere if r is not None and r != room]
            there = others[int(rng.integers(len(others)))]
            frames += [env.reset(pose).rgb for pose in (here, step, there)]
    emb = embedder.embed(frames).reshape(len(picked), 3, -1)
    adjacent = np.sum(emb[:, 0] * emb[:, 1], axis=1)
    other_room = np.sum(emb[:, 0] * emb[:, 2], axis=1)
    assert np.mean(adjacent > other_room) >= 0.95


def test_every_runtime_keeps_the_eager_float32_embedding(embedder):
    """Real renders of the room: each runtime's fp32 embedding has cosine >= 0.999 (the
    acceptance figure) to eager PyTorch's; bf16 is offered but measured below that."""
    from topnav.sim import make_env

    env = make_env("room", seed=0)
    try:
        start = next(iter(env.routes.values())).start
        frames = [env.reset(start).rgb] + [env.step(a).rgb for a in ("left", "forward", "left")]
    finally:
        env.close()
    want = make_embedder(runtime="torch", precision="fp32").embed(frames)
    assert embedder.runtime == "openvino" and embedder.precision == "fp32"  # the default
    for runtime in ("openvino", "onnx"):
        got = make_embedder(runtime=runtime, precision="fp32", threads=1).embed(frames)
        assert np.min(np.sum(got * want, axis=1)) >= 0.999, runtime
    with pytest.raises(ValueError, match="ONNX Runtime"):
        make_embedder(runtime="onnx", precision="bf16")


def test_bench_embedding_reports_speed_and_closeness_to_eager(capsys):
    import json

    from topnav.bench.embedding import main

    assert main(["--json", "--scenes", "room", "--batch", "4"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["runtime"] == "openvino" and report["precision"] == "fp32"
    assert report["ms_per_image_batch1"] > 0
    assert report["cosine_to_eager_fp32_min"] >= 0.999
    assert 0.0 <= report["scenes"]["room"]["recall_at_1"] <= 1.0
