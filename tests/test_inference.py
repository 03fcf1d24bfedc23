"""Optimised inference (topnav.perception.inference): the runtimes agree with eager float32,
exports are cached by weights and rebuilt when damaged, and settings that cannot run are
refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from topnav.perception import inference
from topnav.perception.inference import CompiledModel, resolve_precision, resolve_runtime


def small_net(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(
        torch.nn.Conv2d(3, 16, 3, padding=1), torch.nn.ReLU(),
        torch.nn.Conv2d(16, 8, 3, padding=1, stride=2), torch.nn.ReLU(),
    ).eval()


@pytest.fixture
def cache(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv(inference.CACHE_ENV, str(tmp_path / "models"))
    return tmp_path / "models"


@pytest.fixture(scope="module")
def image() -> torch.Tensor:
    return torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(1))


def test_each_runtime_gives_the_eager_float32_output(cache: Path, image) -> None:
    with torch.inference_mode():
        want = small_net()(image)
    for runtime in ("torch", "openvino", "onnx"):
        model = CompiledModel(small_net(), (image,), name="net", runtime=runtime,
                              precision="fp32", threads=1)
        got = model(image)
        assert got.dtype == torch.float32 and got.shape == want.shape
        np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-4, err_msg=runtime)


def test_outputs_are_the_callers_own_unless_shared(cache: Path, image) -> None:
    other = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(2))
    with torch.inference_mode():
        want = small_net()(image)
    own = CompiledModel(small_net(), (image,), name="net", runtime="openvino", precision="fp32")
    first = own(image)
    own(other)  # the runtime's buffers now hold another output
    np.testing.assert_allclose(first.numpy(), want.numpy(), atol=1e-4)
    shared = CompiledModel(small_net(), (image,), name="net", runtime="openvino",
                           precision="fp32", share_outputs=True)
    np.testing.assert_allclose(shared(image).numpy(), want.numpy(), atol=1e-4)


def test_bf16_is_close_to_float32(cache: Path, image) -> None:
    with torch.inference_mode():
        want = small_net()(image)
    scale = float(want.abs().max())
    for runtime in ("torch", "openvino"):
        got = CompiledModel(small_net(), (image,), name="net", runtime=runtime,
                            precision="bf16")(image)
        # bf16 keeps 8 bits of mantissa: a few parts in a hundred of the output's range.
        assert float((got - want).abs().max()) < 0.05 * scale, runtime


def test_exports_are_cached_by_weights_and_reused(cache: Path, image) -> None:
    CompiledModel(small_net(0), (image,), name="net", runtime="openvino")
    first = sorted(cache.glob("net-*"))
    assert [p.suffix for p in first] == [".bin", ".xml"]
    stamps = [p.stat().st_mtime_ns for p in first]
    CompiledModel(small_net(0), (image,), name="net", runtime="openvino")
    assert sorted(cache.glob("net-*")) == first  # the same weights: no new export
    assert [p.stat().st_mtime_ns for p in first] == stamps
    CompiledModel(small_net(1), (image,), name="net", runtime="openvino")
    assert len(list(cache.glob("net-*.xml"))) == 2  # other weights: another key
    assert not list(cache.glob(".*"))  # no temporary file left behind


def test_a_damaged_cached_export_is_made_again(cache: Path, image) -> None:
    with torch.inference_mode():
        want = small_net()(image)
    CompiledModel(small_net(), (image,), name="net", runtime="onnx")
    (path,) = cache.glob("net-*.onnx")
    path.write_bytes(path.read_bytes()[:100])  # cut short
    got = CompiledModel(small_net(), (image,), name="net", runtime="onnx")(image)
    np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-4)
    assert path.stat().st_size > 1000


def test_a_new_input_shape_is_a_new_export(cache: Path, image) -> None:
    model = CompiledModel(small_net(), (image,), name="net", runtime="openvino")
    bigger = torch.rand(1, 3, 48, 40)
    with torch.inference_mode():
        want = small_net()(bigger)
    np.testing.assert_allclose(model(bigger).numpy(), want.numpy(), atol=1e-4)
    assert len(list(cache.glob("net-*.xml"))) == 2


def test_settings_that_cannot_run_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match="runtime 'tensorrt'"):
        resolve_runtime("tensorrt")
    with pytest.raises(ValueError, match="precision 'fp8'"):
        resolve_precision("fp8")
    with pytest.raises(ValueError, match="ONNX Runtime"):
        resolve_precision("bf16", "onnx")
    with pytest.raises(ValueError, match="CPU only"):
        resolve_runtime("openvino", "cuda")
    assert resolve_runtime("auto", "cpu") == "openvino"
    assert resolve_runtime("auto", "cuda") == "torch"
    assert resolve_precision("auto", "onnx") == "fp32"
    assert resolve_precision("auto", "torch", "cuda") == "fp32"
    native = inference.cpu_has_bf16()
    assert resolve_precision("auto", "openvino") == ("bf16" if native else "fp32")
