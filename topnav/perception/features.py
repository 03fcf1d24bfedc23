"""Local feature backends behind one interface (paper section 3.2.1, step 1 of Algorithm A1).

Extract once per image (so a keyframe's features are computed once and reused), match two
feature sets. Backends:

- ``orb``, ``akaze``, ``brisk``: binary descriptors, Hamming brute force, Lowe ratio test and a
  mutual-nearest check. ``sift``: float descriptors, L2 brute force, the same filters.
  OpenCV 5 keeps AKAZE and BRISK in contrib (``cv2.xfeatures2d``); both locations are tried.
- ``disk+lightglue``, ``aliked+lightglue``: kornia's ``DISK`` or ``ALIKED`` with ``LightGlue``,
  weights loaded offline, never downloaded (:mod:`topnav.perception.lightglue_backends`).

SuperGlue is not offered: no weights with a usable licence are available offline.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from topnav.params import IMAGE_SIZE


def torch_device(device: str) -> Any:
    """The torch device named ``device`` ("cpu", "cuda", "cuda:1"); ValueError saying why
    when this machine has no such device."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"device {device!r}: {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: this machine has no CUDA device "
                         "(torch.cuda.is_available() is False)")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device {device!r}: expected cpu or cuda")
    return dev


@dataclass
class Features:
    """Keypoints (N, 2) float32 (u=col, v=row), descriptors (N, D), scores (N,) float32."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray
    backend: str
    image_size: tuple[int, int] = (IMAGE_SIZE, IMAGE_SIZE)  # (width, height), LightGlue needs it

    def __post_init__(self) -> None:
        self.keypoints = np.asarray(self.keypoints, dtype=np.float32).reshape(-1, 2)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)
        self.descriptors = np.asarray(self.descriptors)
        n = len(self.keypoints)
        if self.descriptors.ndim != 2 or len(self.descriptors) != n or len(self.scores) != n:
            raise ValueError(
                f"Features: keypoints {self.keypoints.shape}, descriptors {self.descriptors.shape} "
                f"and scores {self.scores.shape} must describe the same N keypoints"
            )
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))

    def __len__(self) -> int:
        return len(self.keypoints)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """Plain arrays for np.savez (no object arrays, loads with allow_pickle=False)."""
        return {
            f"{prefix}keypoints": self.keypoints,
            f"{prefix}descriptors": self.descriptors,
            f"{prefix}scores": self.scores,
            f"{prefix}backend": np.array(self.backend),
            f"{prefix}image_size": np.array(self.image_size, dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, d: Any, prefix: str = "") -> Features:
        """Inverse of :meth:`to_arrays`; d is a dict or an NpzFile. Missing keys -> KeyError."""
        names = ("keypoints", "descriptors", "scores", "backend", "image_size")
        missing = [f"{prefix}{n}" for n in names if f"{prefix}{n}" not in d]
        if missing:
            raise KeyError(f"Features.from_arrays: missing arrays {missing}")
        backend = np.asarray(d[f"{prefix}backend"])
        if backend.dtype.kind != "U" or backend.shape != ():
            raise ValueError(f"Features.from_arrays: {prefix}backend must be a string scalar")
        size = np.asarray(d[f"{prefix}image_size"]).reshape(-1)
        if size.shape != (2,):
            raise ValueError(f"Features.from_arrays: {prefix}image_size must be (width, height)")
        return cls(
            keypoints=np.asarray(d[f"{prefix}keypoints"]),
            descriptors=np.asarray(d[f"{prefix}descriptors"]),
            scores=np.asarray(d[f"{prefix}scores"]),
            backend=str(backend),
            image_size=(int(size[0]), int(size[1])),
        )


@dataclass
class Matches:
    """Index pairs into two Features (idx_a into a, idx_b into b) with a score in [0, 1] each."""

    idx_a: np.ndarray
    idx_b: np.ndarray
    scores: np.ndarray

    def __post_init__(self) -> None:
        self.idx_a = np.asarray(self.idx_a, dtype=np.int64).reshape(-1)
        self.idx_b = np.asarray(self.idx_b, dtype=np.int64).reshape(-1)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)
        if not len(self.idx_a) == len(self.idx_b) == len(self.scores):
            raise ValueError("Matches: idx_a, idx_b and scores must have the same length")

    def __len__(self) -> int:
        return len(self.idx_a)

    def points(self, a: Features, b: Features) -> tuple[np.ndarray, np.ndarray]:
        """Matched pixel coordinates: (uv_a (M, 2), uv_b (M, 2))."""
        return a.keypoints[self.idx_a], b.keypoints[self.idx_b]


@runtime_checkable
class FeatureBackend(Protocol):
    """Extracts features from one RGB image and matches two feature sets."""

    name: str

    def extract(self, rgb: np.ndarray) -> Features: ...

    def match(self, a: Features, b: Features) -> Matches: ...


def check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(
            f"rgb must be a uint8 (H, W, 3) image, got dtype {rgb.dtype} and shape {rgb.shape}"
        )
    return rgb


def check_pair(backend: str, a: Features, b: Features) -> None:
    for f in (a, b):
        if f.backend != backend:
            raise ValueError(f"{backend} cannot match features extracted by {f.backend!r}")


def empty_matches() -> Matches:
    return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))


def _cv2_factory(name: str) -> Any:
    """The OpenCV constructor `name` from cv2 or cv2.xfeatures2d (OpenCV 5 moved AKAZE, BRISK)."""
    import cv2

    for module in (cv2, getattr(cv2, "xfeatures2d", None)):
        if module is not None and hasattr(module, name):
            return getattr(module, name)
    raise RuntimeError(
        f"OpenCV {cv2.__version__} has no {name} in cv2 or cv2.xfeatures2d: "
        "install opencv-contrib-python-headless"
    )


def _match_l2(A: np.ndarray, B: np.ndarray, ratio: float, mutual: bool) -> Matches:
    """The brute-force L2 ratio test and mutual check, as one matrix product: the same matches
    as OpenCV's BFMatcher.knnMatch and a loop over its results, in less time (1000 SIFT
    keypoints a side: 45 ms against 61 ms on a loaded 2-core machine)."""
    A, B = A.astype(np.float32, copy=False), B.astype(np.float32, copy=False)
    d2 = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * (A @ B.T)
    np.maximum(d2, 0.0, out=d2)
    rows = np.arange(len(A))
    two = np.argpartition(d2, 1, axis=1)[:, :2]
    dist = d2[rows[:, None], two]
    order = np.argsort(dist, axis=1, kind="stable")
    two = np.take_along_axis(two, order, axis=1)
    dist = np.sqrt(np.take_along_axis(dist, order, axis=1))
    keep = dist[:, 0] < ratio * dist[:, 1]
    ia, ib = rows[keep], two[keep, 0]
    # 1 - d1/d2: 0 at the ratio test's limit of ambiguity, 1 for a unique match.
    scores = 1.0 - dist[keep, 0] / np.maximum(dist[keep, 1], 1e-9)
    if mutual:
        back = np.argmin(d2, axis=0)[ib] == ia
        ia, ib, scores = ia[back], ib[back], scores[back]
    return Matches(ia, ib, scores)


class OpenCVBackend:
    """ORB, SIFT, AKAZE or BRISK with brute-force matching, ratio test and mutual check."""

    def __init__(self, name: str, config: dict[str, Any] | None = None) -> None:
        """``config``: the backend's whole configuration (:func:`topnav.perception.backends.
        make_backend` fills in its defaults)."""
        import cv2

        if name not in ("orb", "sift", "akaze", "brisk"):
            raise ValueError(f"OpenCVBackend: unknown backend {name!r}")
        self.name = name
        self.config = dict(config or {})
        c = self.config
        if name == "orb":
            self._detector = _cv2_factory("ORB_create")(
                nfeatures=int(c["max_keypoints"]), fastThreshold=int(c["fast_threshold"])
            )
        elif name == "sift":
            self._detector = _cv2_factory("SIFT_create")(
                nfeatures=int(c["max_keypoints"]), contrastThreshold=float(c["contrast_threshold"])
            )
        elif name == "akaze":
            self._detector = _cv2_factory("AKAZE_create")(threshold=float(c["threshold"]))
        else:
            self._detector = _cv2_factory("BRISK_create")(thresh=int(c["threshold"]))
        self._norm = cv2.NORM_L2 if name == "sift" else cv2.NORM_HAMMING
        self._matcher = cv2.BFMatcher(self._norm, crossCheck=False)

    def extract(self, rgb: np.ndarray) -> Features:
        import cv2

        rgb = check_rgb(rgb)
        gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        kps, desc = self._detector.detectAndCompute(gray, None)
        dim = self._detector.descriptorSize()
        dtype = np.float32 if self.name == "sift" else np.uint8
        if desc is None or not kps:
            return Features(
                np.zeros((0, 2), np.float32), np.zeros((0, dim), dtype), np.zeros(0, np.float32),
                self.name, (rgb.shape[1], rgb.shape[0]),
            )
        uv = np.array([k.pt for k in kps], dtype=np.float32)
        response = np.array([k.response for k in kps], dtype=np.float32)
        cap = int(self.config["max_keypoints"])
        if len(kps) > cap:  # AKAZE and BRISK have no cap of their own: keep the strongest.
            keep = np.sort(np.argsort(-response, kind="stable")[:cap])
            uv, response, desc = uv[keep], response[keep], desc[keep]
        return Features(uv, desc.astype(dtype, copy=False), response, self.name,
                        (rgb.shape[1], rgb.shape[0]))

    def match(self, a: Features, b: Features) -> Matches:
        check_pair(self.name, a, b)
        if len(a) < 2 or len(b) < 2:
            return empty_matches()
        if self.name == "sift":
            return _match_l2(a.descriptors, b.descriptors, float(self.config["ratio"]),
                             bool(self.config["mutual"]))
        ratio = float(self.config["ratio"])
        knn = self._matcher.knnMatch(a.descriptors, b.descriptors, k=2)
        idx_a, idx_b, scores = [], [], []
        for pair in knn:
            if len(pair) < 2:
                continue
            m, n = pair
            if m.distance < ratio * n.distance:
                idx_a.append(m.queryIdx)
                idx_b.append(m.trainIdx)
                # 1 - d1/d2: 0 at the ratio test's limit of ambiguity, 1 for a unique match.
                scores.append(1.0 - m.distance / max(n.distance, 1e-9))
        if not idx_a:
            return empty_matches()
        ia, ib, sc = np.array(idx_a), np.array(idx_b), np.array(scores, dtype=np.float32)
        if self.config["mutual"]:
            back = self._matcher.match(b.descriptors, a.descriptors)
            best_a = np.full(len(b), -1, np.int64)
            for m in back:
                best_a[m.queryIdx] = m.trainIdx
            keep = best_a[ib] == ia
            ia, ib, sc = ia[keep], ib[keep], sc[keep]
        return Matches(ia, ib, sc)
