"""The feature backends by name: which there are, their default configurations, and the one
factory that builds them (:func:`make_backend`).

The interface and OpenCV's backends live in :mod:`topnav.perception.features`, the learned
ones in :mod:`topnav.perception.lightglue_backends`; both take the whole configuration this
module fills in, so neither imports the other's registry.
"""

from __future__ import annotations

from typing import Any

from topnav.perception.features import FeatureBackend, OpenCVBackend

BACKENDS: tuple[str, ...] = ("orb", "sift", "akaze", "brisk", "disk+lightglue",
                             "aliked+lightglue")
# The learned ones (topnav.perception.lightglue_backends): a runtime, a precision, a device.
LEARNED: tuple[str, ...] = ("disk+lightglue", "aliked+lightglue")
# The paper's matcher (LightGlue, section 5.1), on DISK keypoints: registration's default.
# ALIKED was a little more accurate on the registration bench and as fast, but lost two of
# the seven repeat routes (README, "Perception speed").
DEFAULT_BACKEND = "disk+lightglue"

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



def backend_settings(backend: str, runtime: str = "auto", precision: str = "auto",
                     max_keypoints: int = 0, device: str = "cpu",
                     depth_confidence: float = 0.0) -> dict[str, Any]:
    """The :func:`make_backend` config of ``backend`` run this way ("auto", 0 and "cpu" leave
    the backend's defaults; ``depth_confidence`` is LightGlue's early stop, -1 disables it);
    ValueError for a setting an OpenCV backend has no, or a confidence out of range."""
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
    if max_keypoints:
        settings["max_keypoints"] = int(max_keypoints)
    return settings


def make_backend(name: str, config: dict[str, Any] | None = None) -> FeatureBackend:
    """A feature backend by name (one of BACKENDS); config overrides its DEFAULTS."""
    if name not in BACKENDS:
        raise ValueError(f"unknown feature backend {name!r}; one of {', '.join(BACKENDS)}")
    unknown = set(config or {}) - set(DEFAULTS[name])
    if unknown:
        raise ValueError(
            f"unknown config keys for {name}: {sorted(unknown)}; known: {sorted(DEFAULTS[name])}"
        )
    full = {**DEFAULTS[name], **(config or {})}
    if name in LEARNED:
        from topnav.perception.lightglue_backends import LightGlueBackend

        return LightGlueBackend(name, full)
    return OpenCVBackend(name, full)
