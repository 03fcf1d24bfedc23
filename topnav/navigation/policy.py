"""The MLP navigator (paper 4.1.3, 4.1.4, 5.2.1): dataset, grid training, export, inference.

- Dataset: CSV files with the paper's columns ``x, y, z, q0, q1, q2, q3, rmse, action`` plus the
  reference ``memory_index`` (kept in the file, not used for training). ``x, y, z`` is the
  translation ``t`` of ``T_key_obs`` and ``q`` its Hamilton quaternion (w first), exactly the
  vector of ``RelativePose.as_vector()`` (see topnav.perception.geometry for the convention).
  ``finish`` rows mark the end of a retrace and are dropped on load (paper 4.1.3).
- Training: stratified 80/20 split with a seed, StandardScaler fitted on the training split
  only, MLPClassifier (100, 50) with max_iter 1500 over activation {tanh, relu} x solver
  {adam, sgd}; the grid point with the best weighted F1 on the test split is chosen (ties: the
  first in grid order).
- Export: :class:`PolicyMLP` holds plain arrays (scaler mean/scale, weights, biases) in an
  ``.npz`` that loads with ``allow_pickle=False``; inference is numpy only (scikit-learn is
  imported only for training).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
import warnings
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from topnav.files import PathLike, atomic_write_bytes, sha256_file
from topnav.params import (
    ACTIONS,
    ALL_ACTIONS,
    MLP_ACTIVATIONS,
    MLP_HIDDEN,
    MLP_MAX_ITER,
    MLP_SOLVERS,
    MLP_TEST_FRACTION,
)

FEATURES: tuple[str, ...] = ("x", "y", "z", "q0", "q1", "q2", "q3", "rmse")
COLUMNS: tuple[str, ...] = (*FEATURES, "action", "memory_index")
HIDDEN_ACTIVATIONS: tuple[str, ...] = ("identity", "logistic", "tanh", "relu")
OUTPUT_ACTIVATIONS: tuple[str, ...] = ("softmax", "logistic")
MODEL_FORMAT = "topnav.navigator.v1"
# A quaternion column whose norm is this far from 1 means the columns are mixed up.
_QUAT_NORM_TOL = 1e-3



class DatasetError(ValueError):
    """A navigator CSV that cannot be used; the text names the file, row and column."""


class ModelFileError(ValueError):
    """A navigator model file that is missing, malformed or inconsistent; the text names it."""


# --------------------------------------------------------------------------- dataset


def dataset_row(pose: Any, action: str, memory_index: int | None = None) -> dict[str, Any]:
    """One CSV row from a RelativePose (anything with ``as_vector()``) and the expert's label."""
    vec = np.asarray(pose.as_vector(), dtype=np.float64)
    if vec.shape != (len(FEATURES),):
        raise ValueError(f"pose.as_vector() has shape {vec.shape}, expected ({len(FEATURES)},)")
    row: dict[str, Any] = {name: float(v) for name, v in zip(FEATURES, vec, strict=True)}
    row["action"] = action
    row["memory_index"] = memory_index
    return row


def write_dataset(path: PathLike, rows: Iterable[Mapping[str, Any] | Sequence[Any]]) -> int:
    """Write navigator rows to a CSV (header :data:`COLUMNS`), atomically; returns the row count.

    A row is a mapping with the keys of :data:`COLUMNS` (``memory_index`` may be missing or
    None: written empty) or a sequence in that column order. Floats are written with ``repr``
    so that they read back bit-identical.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    count = 0
    for number, row in enumerate(rows, start=1):
        if isinstance(row, Mapping):
            missing = [c for c in COLUMNS[:-1] if c not in row]
            if missing:
                raise DatasetError(f"{path}: row {number} lacks column(s) {missing}")
            values = [row[c] for c in COLUMNS[:-1]] + [row.get("memory_index")]
        else:
            values = list(row)
            if len(values) not in (len(COLUMNS) - 1, len(COLUMNS)):
                raise DatasetError(
                    f"{path}: row {number} has {len(values)} values, expected {len(COLUMNS)} "
                    f"({', '.join(COLUMNS)})"
                )
            values += [None] * (len(COLUMNS) - len(values))
        out = []
        for name, value in zip(FEATURES, values[: len(FEATURES)], strict=True):
            number_value = float(value)
            if not math.isfinite(number_value):
                raise DatasetError(f"{path}: row {number}, column {name!r}: {value!r} not finite")
            out.append(repr(number_value))
        action = values[len(FEATURES)]
        if action not in ALL_ACTIONS:
            raise DatasetError(
                f"{path}: row {number}, column 'action': {action!r}, expected one of {ALL_ACTIONS}"
            )
        index = values[-1]
        out += [action, "" if index is None else str(int(index))]
        writer.writerow(out)
        count += 1
    atomic_write_bytes(path, buf.getvalue().encode("utf-8"))
    return count


def _load_one(path: Path) -> tuple[list[list[float]], list[str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read navigator dataset: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not a UTF-8 CSV navigator dataset (byte {exc.start}: "
                           f"{exc.reason})") from None
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        raise DatasetError(f"{path}: empty file, expected a CSV header {', '.join(COLUMNS)}")
    header = [h.strip() for h in header]
    missing = [c for c in (*FEATURES, "action") if c not in header]
    if missing:
        raise DatasetError(
            f"{path}: missing column(s) {missing}; header is {header}, expected {list(COLUMNS)}"
        )
    where = {name: header.index(name) for name in (*FEATURES, "action")}
    X: list[list[float]] = []
    y: list[str] = []
    for line_no, fields in enumerate(reader, start=2):
        if not fields:
            continue
        if len(fields) != len(header):
            raise DatasetError(
                f"{path}: row {line_no} has {len(fields)} fields, the header has {len(header)}"
            )
        action = fields[where["action"]].strip()
        if action not in ALL_ACTIONS:
            raise DatasetError(
                f"{path}: row {line_no}, column 'action': {action!r}, expected one of {ALL_ACTIONS}"
            )
        values = []
        for name in FEATURES:
            raw = fields[where[name]]
            try:
                value = float(raw)
            except ValueError:
                raise DatasetError(
                    f"{path}: row {line_no}, column {name!r}: {raw!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise DatasetError(f"{path}: row {line_no}, column {name!r}: {raw!r} not finite")
            values.append(value)
        if values[7] < 0:
            raise DatasetError(f"{path}: row {line_no}, column 'rmse': {values[7]} is negative")
        norm = math.sqrt(sum(v * v for v in values[3:7]))
        if abs(norm - 1.0) > _QUAT_NORM_TOL:
            raise DatasetError(
                f"{path}: row {line_no}, columns q0..q3: quaternion norm {norm:.4f}, expected 1"
            )
        if action == "finish":  # terminal rows are not training data (paper 4.1.3)
            continue
        X.append(values)
        y.append(action)
    return X, y


def load_dataset(paths: PathLike | Iterable[PathLike]) -> tuple[np.ndarray, np.ndarray]:
    """Read and append navigator CSVs -> (X (N, 8) float64, y (N,) str); finish rows dropped."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise DatasetError("no navigator dataset files given")
    X: list[list[float]] = []
    y: list[str] = []
    for path in paths:
        xs, ys = _load_one(path)
        X += xs
        y += ys
    if not X:
        raise DatasetError(f"{', '.join(map(str, paths))}: no training rows (only finish or none)")
    return np.asarray(X, dtype=np.float64), np.asarray(y, dtype=str)


# --------------------------------------------------------------------------- model


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=1, keepdims=True)
    return z


def _logistic(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


_HIDDEN: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "identity": lambda z: z,
    "logistic": _logistic,
    "tanh": np.tanh,
    "relu": lambda z: np.maximum(z, 0.0),
}


@dataclass(frozen=True)
class PolicyMLP:
    """The exported navigator: StandardScaler + MLP as plain float64 arrays, numpy inference.

    ``weights[i]`` has shape (fan_in, fan_out) and ``biases[i]`` (fan_out,), as in sklearn's
    ``coefs_``/``intercepts_``. ``classes`` orders the probabilities. ``meta`` is JSON-able
    training information (config, scores, data hashes).
    """

    mean: np.ndarray
    scale: np.ndarray
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str
    out_activation: str
    classes: tuple[str, ...]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _validate_model(self)

    @classmethod
    def from_sklearn(cls, scaler: Any, mlp: Any, meta: Mapping[str, Any] | None = None
                     ) -> PolicyMLP:
        """Copy the arrays out of a fitted StandardScaler and MLPClassifier."""
        return cls(
            mean=np.array(scaler.mean_, dtype=np.float64),
            scale=np.array(scaler.scale_, dtype=np.float64),
            weights=tuple(np.array(w, dtype=np.float64) for w in mlp.coefs_),
            biases=tuple(np.array(b, dtype=np.float64) for b in mlp.intercepts_),
            activation=str(mlp.activation),
            out_activation=str(mlp.out_activation_),
            classes=tuple(str(c) for c in mlp.classes_),
            meta=dict(meta or {}),
        )

    @property
    def n_features(self) -> int:
        return int(self.mean.shape[0])

    def predict_proba(self, x: Any) -> np.ndarray:
        """Class probabilities (order :attr:`classes`): (n_classes,) for one input, (N, n) for N.

        ``x`` is a feature vector (8,) ``[x, y, z, q0, q1, q2, q3, rmse]``, a batch (N, 8) or
        anything with ``as_vector()`` (a RelativePose).
        """
        if hasattr(x, "as_vector"):
            x = x.as_vector()
        arr = np.asarray(x, dtype=np.float64)
        single = arr.ndim == 1
        a = np.atleast_2d(arr)
        if a.ndim != 2 or a.shape[1] != self.n_features:
            raise ValueError(
                f"navigator input must have shape ({self.n_features},) or (N, {self.n_features})"
                f" [{', '.join(FEATURES)}], got {arr.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError("navigator input contains NaN or infinite values")
        z = (a - self.mean) / self.scale
        hidden = _HIDDEN[self.activation]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            z = z @ w + b
            if i != last:
                z = hidden(z)
        if self.out_activation == "softmax":
            probs = _softmax(z)
        else:  # two classes: one logistic output unit, as sklearn does
            p = _logistic(z[:, 0])
            probs = np.stack([1.0 - p, p], axis=1)
        return probs[0] if single else probs

    def predict(self, x: Any) -> tuple[str, np.ndarray]:
        """(action, probabilities) for one feature vector or RelativePose."""
        probs = self.predict_proba(x)
        if probs.ndim != 1:
            raise ValueError("predict takes one input; use predict_proba for a batch")
        return self.classes[int(np.argmax(probs))], probs

    def save(self, path: PathLike) -> None:
        """Write an ``.npz`` of plain arrays, atomically (temp file + os.replace)."""
        arrays: dict[str, np.ndarray] = {
            "format": np.array(MODEL_FORMAT),
            "mean": self.mean,
            "scale": self.scale,
            "activation": np.array(self.activation),
            "out_activation": np.array(self.out_activation),
            "classes": np.array(self.classes, dtype=str),
            "n_layers": np.array(len(self.weights)),
            "meta_json": np.array(json.dumps(self.meta, sort_keys=True)),
        }
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            arrays[f"W{i}"] = w
            arrays[f"b{i}"] = b
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path: PathLike) -> PolicyMLP:
        """Load a model written by :meth:`save` (``allow_pickle=False``), validating every array."""
        name = str(path)
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except FileNotFoundError:
            raise ModelFileError(f"{name}: navigator model file not found") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise ModelFileError(f"{name}: not a navigator model .npz ({exc})") from exc
        fixed = ("format", "mean", "scale", "activation", "out_activation", "classes",
                 "n_layers", "meta_json")
        missing = [k for k in fixed if k not in data]
        if missing:
            raise ModelFileError(f"{name}: missing array(s) {missing}")
        if str(data["format"]) != MODEL_FORMAT:
            raise ModelFileError(
                f"{name}: format {str(data['format'])!r}, expected {MODEL_FORMAT!r}")
        try:
            n_layers = int(data["n_layers"])
        except (TypeError, ValueError):
            raise ModelFileError(f"{name}: 'n_layers' is not an integer") from None
        layer_keys = [f"{p}{i}" for i in range(max(n_layers, 0)) for p in ("W", "b")]
        missing = [k for k in layer_keys if k not in data]
        extra = sorted(set(data) - set(fixed) - set(layer_keys))
        if n_layers < 1 or missing or extra:
            raise ModelFileError(
                f"{name}: layers inconsistent (n_layers={n_layers}, missing {missing}, "
                f"unexpected {extra})"
            )
        try:
            meta = json.loads(str(data["meta_json"]))
        except json.JSONDecodeError as exc:
            raise ModelFileError(f"{name}: 'meta_json' is not JSON ({exc})") from None
        for key in ("mean", "scale", *layer_keys):
            if data[key].dtype.kind not in "fiu":
                raise ModelFileError(f"{name}: array {key!r} has dtype {data[key].dtype}, "
                                     "expected float")
        try:
            return cls(
                mean=data["mean"].astype(np.float64),
                scale=data["scale"].astype(np.float64),
                weights=tuple(data[f"W{i}"].astype(np.float64) for i in range(n_layers)),
                biases=tuple(data[f"b{i}"].astype(np.float64) for i in range(n_layers)),
                activation=str(data["activation"]),
                out_activation=str(data["out_activation"]),
                classes=tuple(str(c) for c in np.atleast_1d(data["classes"])),
                meta=meta if isinstance(meta, dict) else {"meta": meta},
            )
        except ModelFileError as exc:
            raise ModelFileError(f"{name}: {exc}") from None


def _validate_model(m: PolicyMLP) -> None:
    def bad(text: str) -> ModelFileError:
        return ModelFileError(f"navigator model: {text}")

    for label, arr in (("mean", m.mean), ("scale", m.scale)):
        if not isinstance(arr, np.ndarray) or arr.ndim != 1 or arr.shape[0] < 1:
            raise bad(f"{label!r} must be a 1-D array")
        if not np.all(np.isfinite(arr)):
            raise bad(f"{label!r} has non-finite values")
    if m.mean.shape != m.scale.shape:
        raise bad(f"mean {m.mean.shape} and scale {m.scale.shape} differ in shape")
    if np.any(m.scale <= 0):
        raise bad("'scale' must be positive")
    if len(m.weights) != len(m.biases) or not m.weights:
        raise bad(f"{len(m.weights)} weight matrices but {len(m.biases)} bias vectors")
    fan_in = m.mean.shape[0]
    for i, (w, b) in enumerate(zip(m.weights, m.biases, strict=True)):
        if w.ndim != 2 or w.shape[0] != fan_in:
            raise bad(f"W{i} has shape {w.shape}, expected ({fan_in}, n)")
        if b.shape != (w.shape[1],):
            raise bad(f"b{i} has shape {b.shape}, expected ({w.shape[1]},)")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise bad(f"layer {i} has non-finite weights")
        fan_in = w.shape[1]
    if m.activation not in HIDDEN_ACTIVATIONS:
        raise bad(f"activation {m.activation!r}, expected one of {HIDDEN_ACTIVATIONS}")
    if m.out_activation not in OUTPUT_ACTIVATIONS:
        raise bad(f"out_activation {m.out_activation!r}, expected one of {OUTPUT_ACTIVATIONS}")
    classes = m.classes
    if len(set(classes)) != len(classes) or not set(classes) <= set(ALL_ACTIONS):
        raise bad(f"classes {classes} must be distinct actions of {ALL_ACTIONS}")
    want = 1 if m.out_activation == "logistic" else len(classes)
    if m.out_activation == "logistic" and len(classes) != 2:
        raise bad(f"a logistic output needs 2 classes, got {len(classes)}")
    if fan_in != want:
        raise bad(f"output layer has {fan_in} units, expected {want} for classes {classes}")


# --------------------------------------------------------------------------- training

ProgressFn = Callable[[int, int, dict[str, Any]], None]


def train_policy(
    X: np.ndarray,
    y: np.ndarray,
    seed: int = 0,
    hidden: Sequence[int] = MLP_HIDDEN,
    max_iter: int = MLP_MAX_ITER,
    activations: Sequence[str] = MLP_ACTIVATIONS,
    solvers: Sequence[str] = MLP_SOLVERS,
    test_fraction: float = MLP_TEST_FRACTION,
    progress: ProgressFn | None = None,
    sources: Sequence[PathLike] = (),
    command: str | None = None,
) -> tuple[PolicyMLP, dict[str, Any]]:
    """The paper's protocol (5.2.1): split, scale, grid-train, pick the best test weighted F1.

    ``progress(done, total, entry)`` is called after each grid point. ``sources`` (the CSV
    files) are listed in the report with their SHA-256; ``command`` is the command line that
    reproduces the run. Returns the chosen model and a JSON-able report.
    """
    import sklearn
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.metrics import confusion_matrix, f1_score, precision_recall_fscore_support
    from sklearn.model_selection import train_test_split
    from sklearn.neural_network import MLPClassifier
    from sklearn.preprocessing import StandardScaler

    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=str)
    if X.ndim != 2 or X.shape[1] != len(FEATURES):
        raise ValueError(f"X must have shape (N, {len(FEATURES)}) [{', '.join(FEATURES)}], "
                         f"got {X.shape}")
    if y.shape != (X.shape[0],):
        raise ValueError(f"y must have shape ({X.shape[0]},), got {y.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X contains NaN or infinite values")
    unknown = sorted(set(y.tolist()) - set(ACTIONS))
    if unknown:
        raise ValueError(f"labels {unknown} are not navigator actions {ACTIONS}")
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    if not activations or not solvers:
        raise ValueError("the grid needs at least one activation and one solver")
    labels, counts = np.unique(y, return_counts=True)
    if len(labels) < 2:
        raise ValueError(f"need at least two actions to train, got only {labels.tolist()}")
    if counts.min() < 2:
        rare = labels[counts < 2].tolist()
        raise ValueError(f"stratified split needs >= 2 rows per action; too few for {rare}")

    X_train, X_test, y_train, y_test = train_test_split(
        X, y, test_size=test_fraction, stratify=y, random_state=seed)
    scaler = StandardScaler().fit(X_train)  # fitted on the training split only
    Z_train, Z_test = scaler.transform(X_train), scaler.transform(X_test)

    grid = [(a, s) for a in activations for s in solvers]
    entries: list[dict[str, Any]] = []
    fitted: list[Any] = []
    for done, (activation, solver) in enumerate(grid, start=1):
        mlp = MLPClassifier(hidden_layer_sizes=tuple(int(h) for h in hidden),
                            activation=activation, solver=solver, max_iter=int(max_iter),
                            random_state=seed)
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            mlp.fit(Z_train, y_train)
        train_s = time.perf_counter() - start
        pred = mlp.predict(Z_test)
        entry = {
            "activation": activation,
            "solver": solver,
            "weighted_f1": float(f1_score(y_test, pred, average="weighted", zero_division=0)),
            "accuracy": float(np.mean(pred == y_test)),
            "train_s": round(train_s, 3),
            "n_iter": int(mlp.n_iter_),
            "converged": bool(mlp.n_iter_ < max_iter),
        }
        entries.append(entry)
        fitted.append(mlp)
        if progress is not None:
            progress(done, len(grid), entry)

    best = max(range(len(grid)), key=lambda i: (entries[i]["weighted_f1"], -i))
    mlp = fitted[best]
    pred = mlp.predict(Z_test)
    precision, recall, f1, support = precision_recall_fscore_support(
        y_test, pred, labels=list(ACTIONS), zero_division=0)
    per_class = {
        label: {"precision": float(p), "recall": float(r), "f1": float(f), "support": int(s)}
        for label, p, r, f, s in zip(ACTIONS, precision, recall, f1, support, strict=True)
    }

    def class_counts(values: np.ndarray) -> dict[str, int]:
        return {label: int(np.sum(values == label)) for label in ACTIONS}

    report: dict[str, Any] = {
        "protocol": "paper 5.2.1: stratified split, StandardScaler on the training split, "
                    "MLP grid activation x solver, best weighted F1 on the test split",
        "seed": int(seed),
        "features": list(FEATURES),
        "hidden": [int(h) for h in hidden],
        "max_iter": int(max_iter),
        "test_fraction": float(test_fraction),
        "rows": int(X.shape[0]),
        "data": [{"path": str(p), "sha256": sha256_file(p)} for p in sources],
        "class_counts": {"train": class_counts(y_train), "test": class_counts(y_test)},
        "grid": entries,
        "chosen": {
            **entries[best],
            "per_class": per_class,
            "confusion_labels": list(ACTIONS),
            "confusion": confusion_matrix(y_test, pred, labels=list(ACTIONS)).tolist(),
        },
        "command": command,
        "versions": {"scikit-learn": sklearn.__version__, "numpy": np.__version__},
    }
    meta = {
        "activation": entries[best]["activation"],
        "solver": entries[best]["solver"],
        "weighted_f1": entries[best]["weighted_f1"],
        "seed": int(seed),
        "hidden": [int(h) for h in hidden],
        "max_iter": int(max_iter),
        "data": report["data"],
        "command": command,
    }
    return PolicyMLP.from_sklearn(scaler, mlp, meta), report


def plot_confusion(report: Mapping[str, Any], png_path: PathLike) -> None:
    """Draw the chosen model's confusion matrix (test split) to a PNG, atomically (Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    chosen = report["chosen"]
    labels = list(chosen["confusion_labels"])
    cm = np.asarray(chosen["confusion"], dtype=np.int64)
    if cm.shape != (len(labels), len(labels)):
        raise ValueError(f"confusion matrix {cm.shape} does not match labels {labels}")
    fig = Figure(figsize=(5.0, 4.4), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    image = ax.imshow(cm, cmap="Blues")
    fig.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("predicted")
    ax.set_ylabel("expert label")
    ax.set_title(f"navigator {chosen['activation']} + {chosen['solver']}: "
                 f"weighted F1 {chosen['weighted_f1']:.3f}", fontsize=9)
    top = cm.max() if cm.size else 0
    for (i, j), value in np.ndenumerate(cm):
        ax.text(j, i, str(value), ha="center", va="center",
                color="white" if value > top / 2 else "black")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(png_path, buf.getvalue())
