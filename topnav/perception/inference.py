"""Optimised inference: one way to run a learned network under a chosen runtime and precision.

:class:`CompiledModel` wraps a torch module (DISK's U-Net, the EfficientNet-Lite0 embedder) and
runs it with

- ``torch``: eager PyTorch, in float32 or with the module cast to bfloat16;
- ``openvino``: converted from a trace to OpenVINO IR, compiled for the CPU with an inference
  precision hint (``bf16`` runs on AMX / AVX512-BF16, ``f32`` elsewhere);
- ``onnx``: exported to ONNX and run by ONNX Runtime (float32: its CPU kernels have no bf16
  convolutions).

Runtime ``auto`` is openvino on the CPU (the fastest here, see the README's stage table) and
torch on a GPU. Precision ``auto`` is bf16 where the CPU has it natively and fp32 otherwise;
without native bf16 a CPU emulates it, slower than fp32. Exported models are cached on disk under
:func:`cache_dir`, keyed by a hash of the weights, the input shapes and the library versions,
so a process starts in well under a second after the first export. The wrapper is itself a
torch module (tensors in, tensors out), so it can stand in for the network it wraps.

Shapes are static per export: a new input shape is a new trace (cached too). The callers feed
one shape (256 x 256 frames), so that costs one export per model and machine.

Outputs are the caller's own, except with ``share_outputs`` (OpenVINO): then they are views of
the runtime's buffers until the next call, which the feature extractors take for their dense
maps (DISK's is 33 MB a frame, and its copies cost a quarter of the extraction).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import logging
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch

from topnav.files import atomic_output, atomic_write_files

RUNTIMES: tuple[str, ...] = ("auto", "torch", "openvino", "onnx")
PRECISIONS: tuple[str, ...] = ("auto", "fp32", "bf16")

CACHE_ENV = "TOPNAV_CACHE"

# OpenVINO's converter sends usage telemetry when opted in: every socket here goes to
# loopback, so opt out before openvino is first imported (a user's own setting wins).
os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")

log = logging.getLogger("topnav.inference")


def cache_dir() -> Path:
    """Where exported models live: ``$TOPNAV_CACHE`` or ``~/.cache/topnav/models``."""
    root = os.environ.get(CACHE_ENV)
    return Path(root).expanduser() if root else Path.home() / ".cache" / "topnav" / "models"


def cpu_has_bf16() -> bool:
    """True where the CPU computes bfloat16 natively (AMX or AVX512-BF16)."""
    # The probes are private torch functions: a missing one means no.
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


def resolve_runtime(runtime: str, device: str = "cpu") -> str:
    """The runtime a setting names on ``device`` ("auto": openvino on the CPU, else torch)."""
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime {runtime!r}: expected one of {', '.join(RUNTIMES)}")
    on_cpu = str(device).startswith("cpu")
    if runtime == "auto":
        return "openvino" if on_cpu else "torch"
    if not on_cpu and runtime != "torch":
        raise ValueError(f"runtime {runtime!r} runs on the CPU only; device {device!r} needs "
                         "runtime torch")
    return runtime


def resolve_precision(precision: str, runtime: str = "torch", device: str = "cpu") -> str:
    """"fp32" or "bf16" for a setting of ``precision`` under ``runtime`` on ``device``;
    ValueError naming the setting for an unknown value or a combination that cannot run."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    runtime = resolve_runtime(runtime, device)
    if precision == "auto":
        # A GPU runs float32 here; bf16 is this project's CPU choice.
        native = str(device).startswith("cpu") and cpu_has_bf16()
        return "bf16" if native and runtime != "onnx" else "fp32"
    if precision == "bf16" and runtime == "onnx":
        raise ValueError("precision bf16: ONNX Runtime's CPU kernels run fp32 only; use runtime "
                         "openvino or torch for bf16")
    return precision


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "none"


def model_key(module: torch.nn.Module, inputs: tuple[torch.Tensor, ...], runtime: str) -> str:
    """A hash of the module's weights, the input shapes and the versions an export depends on."""
    h = hashlib.sha256()
    for name, tensor in module.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    h.update(repr([tuple(x.shape) for x in inputs]).encode())
    for dist in ("torch", "kornia", "openvino" if runtime == "openvino" else "onnx"):
        h.update(f"{dist}={_version(dist)}".encode())
    return h.hexdigest()[:16]


def _trace(module: torch.nn.Module, inputs: tuple[torch.Tensor, ...]) -> Any:
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about Python values taken as constants
        # check_trace off: a second trace of kornia's modules differs in names only.
        return torch.jit.trace(module, inputs, check_trace=False)


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    return x.contiguous(memory_format=torch.channels_last) if x.dim() == 4 else x


class CompiledModel(torch.nn.Module):
    """``module`` run under ``runtime`` at ``precision``; tensors in, tensors (or one) out.

    ``threads`` is the runtime's thread count (openvino, onnx); eager torch uses the process's
    ``torch.set_num_threads``. ``name`` names the cache files. ``share_outputs``: OpenVINO's
    outputs are views of its buffers, valid until the next call (see the module text).
    """

    def __init__(self, module: torch.nn.Module, example: tuple[torch.Tensor, ...], *, name: str,
                 runtime: str = "torch", precision: str = "fp32", threads: int | None = None,
                 device: str = "cpu", share_outputs: bool = False) -> None:
        super().__init__()
        self.runtime = runtime = resolve_runtime(runtime, device)
        self.precision = resolve_precision(precision, runtime, device)
        self.name = name
        self._threads = threads
        self._share_outputs = share_outputs
        self._device = torch.device(device)
        self._module = module.eval()
        self._dtype = torch.bfloat16 if self.precision == "bf16" else torch.float32
        self._compiled: dict[tuple, Any] = {}  # per input shapes: the runtime's callable
        if runtime == "torch":
            # channels_last: oneDNN's convolutions are faster in it (DISK's U-Net in bf16: 69 ms
            # contiguous, 53 ms channels_last on 2 cores).
            self._module.to(self._device, self._dtype).to(memory_format=torch.channels_last)
        else:
            self._compile(example)

    def __repr__(self) -> str:
        return f"CompiledModel({self.name}, runtime={self.runtime}, precision={self.precision})"

    def _compile(self, inputs: tuple[torch.Tensor, ...]) -> Any:
        shapes = tuple(tuple(x.shape) for x in inputs)
        if shapes in self._compiled:
            return self._compiled[shapes]
        key = f"{self.name}-{model_key(self._module, inputs, self.runtime)}"
        load = self._openvino if self.runtime == "openvino" else self._onnx
        try:
            runner = load(key, inputs)
        except Exception as exc:  # the runtimes raise their own types for an unreadable file
            cached = sorted(cache_dir().glob(f"{key}.*"))
            if not cached:
                raise
            # A damaged cache file (a disk filled up, a copy cut short): export it again, once.
            log.warning("cached model %s unreadable (%s): exporting it again", cached[0], exc)
            for path in cached:
                path.unlink(missing_ok=True)
            runner = load(key, inputs)
        self._compiled[shapes] = runner
        return runner

    def _openvino(self, key: str, inputs: tuple[torch.Tensor, ...]) -> Any:
        import openvino as ov

        xml = cache_dir() / f"{key}.xml"
        if not xml.is_file():
            # OpenVINO writes the pair itself; it lands in the cache as one atomic write, the
            # .xml (what a reader looks for) after the .bin.
            with tempfile.TemporaryDirectory() as tmp:
                saved = Path(tmp) / xml.name
                ov.save_model(ov.convert_model(_trace(self._module.float(), inputs)), saved,
                              compress_to_fp16=False)
                atomic_write_files({xml.with_suffix(".bin"): saved.with_suffix(".bin").read_bytes(),
                                    xml: saved.read_bytes()})
        config = {"INFERENCE_PRECISION_HINT": "bf16" if self.precision == "bf16" else "f32",
                  "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        if self._threads:
            config["INFERENCE_NUM_THREADS"] = int(self._threads)
        compiled = ov.Core().compile_model(str(xml), "CPU", config)
        request = compiled.create_infer_request()

        def run(*arrays: Any) -> list[Any]:
            # Unshared, infer copies each output out of the request's buffers (which the next
            # call reuses).
            results = request.infer(list(arrays), share_outputs=self._share_outputs)
            return [results[out] for out in compiled.outputs]

        return run

    def _onnx(self, key: str, inputs: tuple[torch.Tensor, ...]) -> Any:
        import onnxruntime as ort

        path = cache_dir() / f"{key}.onnx"
        if not path.is_file():
            with atomic_output(path) as tmp, torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation note
                torch.onnx.export(self._module.float(), inputs, str(tmp), dynamo=False,
                                  opset_version=17)
        options = ort.SessionOptions()
        if self._threads:
            options.intra_op_num_threads = int(self._threads)
            options.inter_op_num_threads = 1
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        names = [i.name for i in session.get_inputs()]

        def run(*arrays: Any) -> list[Any]:
            return session.run(None, dict(zip(names, arrays, strict=True)))

        return run

    def forward(self, *inputs: torch.Tensor) -> Any:
        if self.runtime == "torch":
            with torch.inference_mode():
                out = self._module(*(_channels_last(x.to(self._device, self._dtype))
                                     for x in inputs))
            outs = out if isinstance(out, tuple) else (out,)
            outs = tuple(o.float() for o in outs)
        else:
            run = self._compile(inputs)
            arrays = [x.detach().to("cpu", torch.float32).contiguous().numpy() for x in inputs]
            outs = tuple(torch.from_numpy(o) for o in run(*arrays))
        return outs[0] if len(outs) == 1 else outs
