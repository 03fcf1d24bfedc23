"""The feature backends by name: which there are, their default configurations, and the one
factory that builds them (:func:`make_backend`).

The interface and OpenCV's backends live in :mod:`topnav.perception.features`, the learned
ones in :mod:`topnav.perception.lightglue_backends` (DISK, ALIKED) and
:mod:`topnav.perception.xfeat_backends` (XFeat); all take the whole configuration this module
fills in, so none imports the registry.
"""

from __future__ import annotations

from typing import Any

from topnav.perception.cpu import machine
from topnav.perception.features import FeatureBackend, OpenCVBackend

BACKENDS: tuple[str, ...] = ("orb", "sift", "akaze", "brisk", "disk+lightglue",
                             "aliked+lightglue", "xfeat+lighterglue", "xfeat")
# The learned ones (topnav.perception.lightglue_backends, .xfeat_backends): a runtime, a
# precision, a device.
LEARNED: tuple[str, ...] = ("disk+lightglue", "aliked+lightglue", "xfeat+lighterglue", "xfeat")
XFEAT: tuple[str, ...] = ("xfeat+lighterglue", "xfeat")
# Registration's default, on every device: AUTO_BACKEND. The runtime and precision it runs
# at follow the machine (topnav.perception.inference: OpenVINO, in bf16 where the CPU has it
# natively; torch on a GPU).
AUTO = "auto"
DEFAULT_BACKEND = AUTO
# XFeat + LighterGlue, its network fed the image upsampled twice: it keeps 7 of 7 repeat
# routes, is within 0.01 m and 0.2 deg of DISK's registration, and steps faster than DISK +
# LightGlue on both CPUs measured, 2.8x on a 2-core AVX2 EPYC (fp32) and 1.2x on a 2-core
# AVX512-BF16 EPYC (bf16). On maps with data-chosen thresholds the paper suite passes with it
# on both, and not with DISK (bf16, on the second). The maps come from the registrations, not
# the device, so a GPU runs it too (none was lent to time one), and a map taught on one
# machine serves the other. At 256 x 256 it had lost 3 of the 7 routes. DISK + LightGlue,
# the paper's matcher (section 5.1), is named by its name (README, "Perception speed", "Maps
# without tuning").
AUTO_BACKEND = "xfeat+lighterglue"

# Default configuration of each backend; `make_backend(name, config)` overrides keys.
DEFAULTS: dict[str, dict[str, Any]] = {
    # ORB: FAST threshold lowered from 20 so the sim's smooth textures still give keypoints.
    "orb": {"max_keypoints": 1000, "fast_threshold": 10, "ratio": 0.8, "mutual": True},
    "sift": {"max_keypoints": 1000, "contrast_threshold": 0.02, "ratio": 0.8, "mutual": True},
    "akaze": {"max_keypoints": 1000, "threshold": 0.0005, "ratio": 0.8, "mutual": True},
    "brisk": {"max_keypoints": 1000, "threshold": 20, "ratio": 0.8, "mutual": True},
    "disk+lightglue": {
        # 512: 256 was within 0.002 m and 0.03 deg on the registration bench and its LightGlue
        # 40% faster, but lost three of the seven repeat routes (README, "Perception speed").
        "max_keypoints": 512,
        # DISK's U-Net: "auto" is openvino on the CPU, torch on a GPU (topnav.perception.inference).
        "runtime": "auto",
        # U-Net and LightGlue: "auto" is bf16 where the CPU has it natively (AMX /
        # AVX512-BF16), else fp32; checked against fp32 on `topnav bench registration`.
        "precision": "auto",
        "filter_threshold": 0.1,  # LightGlue's match-score threshold
        # LightGlue's early stop (-1 disables; its own default is 0.95). 0.8 was as accurate
        # on `topnav bench registration` (0.0003 m, 0.002 deg from DISK + LightGlue fp32 at
        # 0.95), kept 7 of 7 routes on `topnav bench repeat`, and halved the loop's matching.
        "depth_confidence": 0.8,
        # LightGlue point pruning off (-1): it changes tensor shapes every layer, which on CPU
        # costs more (new oneDNN kernels) than the pruned points save.
        "width_confidence": -1,
        "disk_weights": None,  # explicit path to disk-depth-save.pth
        "lightglue_weights": None,  # explicit path to disk_lightglue.pth
        "threads": None,  # torch.set_num_threads when set
        "device": "cpu",  # or "cuda" (a GPU host: `registration.device`)
    },
}
# ALIKED: the same LightGlue settings; its own network and weights.
DEFAULTS["aliked+lightglue"] = {
    **{k: v for k, v in DEFAULTS["disk+lightglue"].items() if k != "disk_weights"},
    # torch: OpenVINO ran ALIKED-n16's backbone slower, 89 ms against 48 ms in bf16 (its
    # deformable convolutions become gathers; `topnav bench registration`, 346 frames).
    "runtime": "torch",
    "model": "aliked-n16",  # or aliked-n32
    "max_keypoints": 256,
    "aliked_weights": None,  # explicit path to aliked-n16.pth / aliked-n32.pth
    "lightglue_weights": None,  # explicit path to aliked_lightglue.pth
}
DEFAULTS["xfeat+lighterglue"] = {
    # 512: 1024 was more accurate on 200 bench pairs (0.006 against 0.007 m median) but
    # LighterGlue took twice as long.
    "max_keypoints": 512,
    # The network sees the image at twice its size: its descriptors come from a 1/8-resolution
    # map, which at 256 x 256 (32 x 32 cells) could not tell one floor tile or wall panel from
    # the next, so a keyframe 1.3-1.6 m down a corridor registered as the frame itself
    # (identity), and the repeat skipped keyframes. At 2x, those pairs registered within
    # 0.01 m; extraction costs 16 -> 43 ms on the AVX2 EPYC.
    "upsample": 2.0,
    "detection_threshold": 0.05,  # XFeat's own: the keypoint heatmap value to exceed
    # XFeat's backbone: "auto" is openvino on the CPU (faster than torch and onnx here).
    "runtime": "auto",
    "precision": "auto",  # "auto" is bf16 where the CPU has it natively, else fp32
    "filter_threshold": 0.1,  # LighterGlue's match-score threshold (XFeat's min_conf)
    # Early stop and point pruning at 0.95 (XFeat turns the early stop off): as accurate on
    # 200 bench pairs as neither (0.0070 against 0.0071 m median), LighterGlue a third faster.
    "depth_confidence": 0.95,
    "width_confidence": 0.95,
    "xfeat_weights": None,  # explicit path to xfeat.pt
    "lighterglue_weights": None,  # explicit path to xfeat-lighterglue.pt
    "threads": None,  # torch.set_num_threads when set
    "device": "cpu",  # or "cuda"
}
# XFeat's own matcher: mutual nearest neighbours, no LighterGlue.
DEFAULTS["xfeat"] = {
    **{k: v for k, v in DEFAULTS["xfeat+lighterglue"].items()
       if k not in ("filter_threshold", "depth_confidence", "width_confidence",
                    "lighterglue_weights")},
    # 1024: matching them costs little, and on 200 bench pairs the median error fell from
    # 0.008 to 0.0065 m (p90 0.029 to 0.023 m).
    "max_keypoints": 1024,
    # A match's cosine similarity must exceed it. XFeat.match's 0.82 dropped matches RANSAC
    # needed (p90 0.037 against 0.029 m at 512 keypoints); 0.7 kept as many as no threshold.
    "min_cossim": 0.7,
}



def resolve_backend(name: str) -> str:
    """``name``, or AUTO_BACKEND for ``auto``; ValueError for an unknown one."""
    if name == AUTO:
        return AUTO_BACKEND
    if name not in BACKENDS:
        raise ValueError(f"unknown feature backend {name!r}; one of {AUTO}, {', '.join(BACKENDS)}")
    return name


def describe_backend(name: str, runtime: str = "auto", precision: str = "auto",
                     device: str = "cpu") -> str:
    """One line on how ``name`` runs here: ``xfeat+lighterglue (auto on AMD EPYC: avx2, fma),
    runtime openvino, precision fp32``; ValueError for a setting that cannot run."""
    backend = resolve_backend(name)
    cpu = machine()
    why = (f" (auto on {cpu['cpu']}: {', '.join(cpu['isa']) or 'no AVX2'}"
           f"{'' if str(device).startswith('cpu') else ', device ' + device})"
           if name == AUTO else "")
    if backend not in LEARNED:
        return f"{backend}{why}, OpenCV on the CPU"
    from topnav.perception.inference import resolve_precision, resolve_runtime

    runtime = resolve_runtime(DEFAULTS[backend]["runtime"] if runtime == "auto" else runtime,
                              device)
    precision = resolve_precision(
        DEFAULTS[backend]["precision"] if precision == "auto" else precision, runtime, device)
    return f"{backend}{why}, runtime {runtime}, precision {precision}"


def backend_settings(backend: str, runtime: str = "auto", precision: str = "auto",
                     max_keypoints: int = 0, device: str = "cpu",
                     depth_confidence: float = 0.0) -> dict[str, Any]:
    """The :func:`make_backend` config of ``backend`` run this way ("auto", 0 and "cpu" leave
    the backend's defaults; ``depth_confidence`` is LightGlue's early stop, -1 disables it);
    ValueError for a setting the backend has no (OpenCV's: runtime, precision, device and
    LightGlue's; ``xfeat``'s: LightGlue's), or a confidence out of range."""
    backend = resolve_backend(backend)
    settings: dict[str, Any] = {k: v for k, v in (("runtime", runtime), ("precision", precision))
                                if v != "auto"}
    if device != "cpu":
        settings["device"] = device
    if depth_confidence:
        if not (depth_confidence == -1 or 0 < depth_confidence <= 1):
            raise ValueError(f"depth_confidence {depth_confidence:g}: expected -1 (no early "
                             "stop) or a fraction in (0, 1]")
        settings["depth_confidence"] = float(depth_confidence)
    if backend not in LEARNED and settings:
        raise ValueError(f"{', '.join(sorted(settings))}: backend {backend} is OpenCV's, on "
                         "the CPU, with no such setting")
    if "depth_confidence" in settings and "depth_confidence" not in DEFAULTS[backend]:
        raise ValueError(f"depth_confidence: backend {backend} matches without LightGlue, "
                         "with no such setting")
    if max_keypoints:
        settings["max_keypoints"] = int(max_keypoints)
    return settings


def make_backend(name: str, config: dict[str, Any] | None = None) -> FeatureBackend:
    """A feature backend by name (one of BACKENDS, or ``auto``: AUTO_BACKEND); config
    overrides its DEFAULTS."""
    name = resolve_backend(name)
    unknown = set(config or {}) - set(DEFAULTS[name])
    if unknown:
        raise ValueError(
            f"unknown config keys for {name}: {sorted(unknown)}; known: {sorted(DEFAULTS[name])}"
        )
    full = {**DEFAULTS[name], **(config or {})}
    if name in XFEAT:
        from topnav.perception.xfeat_backends import XFeatBackend

        return XFeatBackend(name, full)
    if name in LEARNED:
        from topnav.perception.lightglue_backends import LightGlueBackend

        return LightGlueBackend(name, full)
    return OpenCVBackend(name, full)
