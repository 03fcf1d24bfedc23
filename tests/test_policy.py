"""Navigator dataset, grid training, numpy export and `topnav train` (paper 4.1.4, 5.2.1)."""

from __future__ import annotations

import json
import math
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import cam_world
from sklearn.neural_network import MLPClassifier
from sklearn.preprocessing import StandardScaler

from topnav.navigation.policy import (
    COLUMNS,
    DatasetError,
    ModelFileError,
    PolicyMLP,
    dataset_row,
    load_dataset,
    plot_confusion,
    train_policy,
    write_dataset,
)
from topnav.params import ACTIONS
from topnav.perception import geometry
from topnav.perception.registration import RelativePose

SMALL = {"hidden": (16, 8), "max_iter": 300}




def gt_pose(obs: tuple, key: tuple, rmse: float = 0.01) -> RelativePose:
    T = np.linalg.inv(cam_world(*key)) @ cam_world(*obs)
    R, t = T[:3, :3], T[:3, 3]
    return RelativePose(R, t, geometry.quat_from_matrix(R), rmse, 100, 90, True, "")


def label(obs: tuple, key: tuple) -> str:
    """A ground-truth expert like the retracing labeller: reach, else turn, else forward."""
    dx, dy = key[0] - obs[0], key[1] - obs[1]
    if math.hypot(dx, dy) < 0.15:
        return "update"
    err = math.atan2(dy, dx) - obs[2]
    err = math.atan2(math.sin(err), math.cos(err))
    if abs(err) > math.radians(5.0):
        return "left" if err > 0 else "right"
    return "forward"


def synthetic_rows(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    while len(rows) < n:
        key = (0.0, 0.0, rng.uniform(-math.pi, math.pi))
        r = rng.choice([rng.uniform(0.0, 0.15), rng.uniform(0.15, 1.5)])
        a = rng.uniform(-math.pi, math.pi)
        obs = (r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi, math.pi))
        rows.append(dataset_row(gt_pose(obs, key, rng.uniform(0.005, 0.05)), label(obs, key),
                                memory_index=len(rows) % 7))
    return rows


@pytest.fixture(scope="module")
def trained() -> tuple:
    rows = synthetic_rows(600, seed=1)
    X = np.array([[r[c] for c in COLUMNS[:8]] for r in rows])
    y = np.array([r["action"] for r in rows])
    return (X, y, *train_policy(X, y, seed=0, **SMALL))


# --------------------------------------------------------------------------- dataset


def test_dataset_round_trip_drops_finish(tmp_path: Path) -> None:
    rows = synthetic_rows(20, seed=2)
    rows.append({**rows[0], "action": "finish", "memory_index": None})
    path = tmp_path / "a.csv"
    assert write_dataset(path, rows) == 21
    assert path.read_text().splitlines()[0] == ",".join(COLUMNS)
    X, y = load_dataset([path])
    assert X.shape == (20, 8) and X.dtype == np.float64 and y.shape == (20,)
    want = np.array([[r[c] for c in COLUMNS[:8]] for r in rows[:20]])
    assert np.array_equal(X, want)  # repr floats read back bit-identical
    assert list(y) == [r["action"] for r in rows[:20]]
    X2, _ = load_dataset([path, path])
    assert X2.shape == (40, 8)
    assert not list(tmp_path.glob("*.tmp"))


def test_dataset_row_matches_as_vector() -> None:
    pose = gt_pose((0.1, 0.2, 0.3), (1.0, 0.0, 0.0))
    row = dataset_row(pose, "forward", 3)
    assert [row[c] for c in COLUMNS[:8]] == pose.as_vector().tolist()
    assert row["action"] == "forward" and row["memory_index"] == 3


GOOD = "x,y,z,q0,q1,q2,q3,rmse,action,memory_index\n0.1,0,0.5,1,0,0,0,0.01,forward,0\n"


@pytest.mark.parametrize("text, words", [
    ("", ["empty"]),
    ("x,y,z,q0,q1,q2,q3,action\n0,0,0,1,0,0,0,left\n", ["missing", "rmse"]),
    (GOOD + "0.1,0,abc,1,0,0,0,0.01,left,1\n", ["row 3", "'z'", "abc"]),
    (GOOD + "0.1,0,0.5,1,0,0,0,0.01,jump,1\n", ["row 3", "'action'", "jump"]),
    (GOOD + "0.1,0,0.5,1,0,0,0,nan,left,1\n", ["row 3", "'rmse'", "not finite"]),
    (GOOD + "0.1,0,0.5,1,0,0,0,-1,left,1\n", ["row 3", "rmse", "negative"]),
    (GOOD + "0.1,0,0.5,2,0,0,0,0.01,left,1\n", ["row 3", "quaternion norm"]),
    (GOOD + "0.1,0,0.5,1,0,0\n", ["row 3", "fields"]),
    ("x,y,z,q0,q1,q2,q3,rmse,action\n0,0,1,1,0,0,0,0,finish\n", ["no training rows"]),
])
def test_bad_dataset_names_file_row_column(tmp_path: Path, text: str, words: list[str]) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DatasetError) as err:
        load_dataset(path)
    for word in [str(path), *words]:
        assert word in str(err.value)


def test_missing_dataset_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="nope.csv"):
        load_dataset([tmp_path / "nope.csv"])


def test_write_dataset_rejects_bad_rows(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="'action'"):
        write_dataset(tmp_path / "x.csv", [[0, 0, 1, 1, 0, 0, 0, 0.1, "fly", 0]])
    with pytest.raises(DatasetError, match="not finite"):
        write_dataset(tmp_path / "x.csv", [[0, 0, 1, 1, 0, 0, 0, math.inf, "left"]])
    with pytest.raises(DatasetError, match="lacks"):
        write_dataset(tmp_path / "x.csv", [{"x": 0.0}])
    assert not (tmp_path / "x.csv").exists()


# --------------------------------------------------------------------------- training


def test_training_report(trained: tuple) -> None:
    X, y, model, report = trained
    assert [(g["activation"], g["solver"]) for g in report["grid"]] == [
        ("tanh", "adam"), ("tanh", "sgd"), ("relu", "adam"), ("relu", "sgd")]
    best = max(g["weighted_f1"] for g in report["grid"])
    chosen = report["chosen"]
    assert chosen["weighted_f1"] == best
    assert chosen["weighted_f1"] > 0.8  # a learnable synthetic expert
    assert chosen["confusion_labels"] == list(ACTIONS)
    cm = np.array(chosen["confusion"])
    assert cm.shape == (4, 4)
    test_counts = report["class_counts"]["test"]
    assert cm.sum() == sum(test_counts.values()) == round(0.2 * len(y))
    assert cm.sum(axis=1).tolist() == [test_counts[a] for a in ACTIONS]
    assert sum(report["class_counts"]["train"].values()) == len(y) - cm.sum()
    for a in ACTIONS:  # stratified: each class split about 80/20
        total = int(np.sum(y == a))
        assert abs(test_counts[a] - 0.2 * total) <= 1
        assert set(chosen["per_class"][a]) == {"precision", "recall", "f1", "support"}
    assert report["seed"] == 0 and report["rows"] == len(y)
    assert all(g["train_s"] >= 0 and g["n_iter"] >= 1 for g in report["grid"])
    json.dumps(report)  # JSON-able
    assert model.meta["activation"] == chosen["activation"]
    assert model.classes == tuple(sorted(set(y)))


def test_training_is_seeded(trained: tuple) -> None:
    X, y, model, report = trained
    model2, report2 = train_policy(X, y, seed=0, activations=("tanh",), solvers=("adam",),
                                      **SMALL)
    first = report["grid"][0]
    assert report2["grid"][0]["weighted_f1"] == first["weighted_f1"]
    assert report2["class_counts"] == report["class_counts"]


def test_training_rejects_bad_input() -> None:
    X = np.zeros((10, 8))
    with pytest.raises(ValueError, match="labels"):
        train_policy(X, np.array(["jump"] * 10))
    with pytest.raises(ValueError, match="shape"):
        train_policy(np.zeros((10, 7)), np.array(["left"] * 10))
    with pytest.raises(ValueError, match="at least two actions"):
        train_policy(X, np.array(["left"] * 10))
    with pytest.raises(ValueError, match="too few"):
        train_policy(X, np.array(["left"] * 9 + ["right"]))


def test_scaler_fitted_on_training_split_only(trained: tuple) -> None:
    X, y, model, _ = trained
    assert not np.allclose(model.mean, X.mean(axis=0))  # the whole set's mean differs
    assert model.mean.shape == (8,) and np.all(model.scale > 0)


# --------------------------------------------------------------------------- export + inference


def _fit(X: np.ndarray, y: np.ndarray, activation: str) -> tuple:
    scaler = StandardScaler().fit(X)
    mlp = MLPClassifier(hidden_layer_sizes=(12, 6), activation=activation, max_iter=200,
                        random_state=0).fit(scaler.transform(X), y)
    return scaler, mlp


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("activation", ["tanh", "relu", "logistic", "identity"])
def test_numpy_inference_matches_sklearn(trained: tuple, activation: str) -> None:
    X, y, _, _ = trained
    scaler, mlp = _fit(X, y, activation)
    model = PolicyMLP.from_sklearn(scaler, mlp)
    want = mlp.predict_proba(scaler.transform(X))
    got = model.predict_proba(X)
    assert np.max(np.abs(got - want)) < 1e-6
    action, probs = model.predict(X[3])
    assert action == mlp.predict(scaler.transform(X[3:4]))[0]
    assert np.allclose(probs, want[3], atol=1e-6)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_binary_model_matches_sklearn(trained: tuple) -> None:
    X, y, _, _ = trained
    keep = np.isin(y, ["left", "right"])
    scaler, mlp = _fit(X[keep], y[keep], "tanh")
    model = PolicyMLP.from_sklearn(scaler, mlp)
    assert model.out_activation == "logistic" and model.classes == ("left", "right")
    want = mlp.predict_proba(scaler.transform(X[keep]))
    assert np.max(np.abs(model.predict_proba(X[keep]) - want)) < 1e-6


def test_predict_accepts_relative_pose(trained: tuple) -> None:
    _, _, model, _ = trained
    pose = gt_pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    action, probs = model.predict(pose)
    assert np.array_equal(probs, model.predict_proba(pose.as_vector()))
    assert action == model.classes[int(np.argmax(probs))]
    assert probs.shape == (len(model.classes),) and abs(probs.sum() - 1.0) < 1e-9
    with pytest.raises(ValueError, match="shape"):
        model.predict_proba(np.zeros(7))
    with pytest.raises(ValueError, match="NaN"):
        model.predict_proba(np.full(8, np.nan))


def test_save_load_round_trip(trained: tuple, tmp_path: Path) -> None:
    X, _, model, _ = trained
    path = tmp_path / "m" / "navigator.npz"
    model.save(path)
    assert not list(path.parent.glob("*.tmp"))
    loaded = PolicyMLP.load(path)
    assert loaded.classes == model.classes and loaded.activation == model.activation
    assert loaded.meta == json.loads(json.dumps(model.meta))
    assert np.array_equal(loaded.predict_proba(X), model.predict_proba(X))
    with np.load(path, allow_pickle=False) as npz:  # plain arrays, no object dtype
        assert all(npz[k].dtype != object for k in npz.files)


def _rewrite(src: Path, dst: Path, **changes) -> None:
    with np.load(src, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    np.savez(dst, **data)


@pytest.mark.parametrize("changes, words", [
    ({"W1": None}, ["missing", "W1"]),
    ({"W0": np.zeros((7, 16))}, ["W0", "shape"]),
    ({"b2": np.zeros(3)}, ["b2"]),
    ({"activation": np.array("swish")}, ["activation", "swish"]),
    ({"classes": np.array(["forward", "left", "left", "update"])}, ["classes"]),
    ({"scale": np.zeros(8)}, ["scale", "positive"]),
    ({"format": np.array("other")}, ["format"]),
    ({"meta_json": np.array("{")}, ["meta_json"]),
    ({"extra": np.zeros(2)}, ["unexpected", "extra"]),
])
def test_bad_model_file_names_it(trained: tuple, tmp_path: Path, changes: dict,
                                 words: list[str]) -> None:
    _, _, model, _ = trained
    good, bad = tmp_path / "good.npz", tmp_path / "bad.npz"
    model.save(good)
    _rewrite(good, bad, **changes)
    with pytest.raises(ModelFileError) as err:
        PolicyMLP.load(bad)
    for word in [str(bad), *words]:
        assert word in str(err.value)


def test_unreadable_model_files(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="not found"):
        PolicyMLP.load(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(ModelFileError, match="junk.npz"):
        PolicyMLP.load(junk)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, mean=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ModelFileError, match="pickled.npz"):
        PolicyMLP.load(pickled)


def test_plot_confusion(trained: tuple, tmp_path: Path) -> None:
    _, _, _, report = trained
    png = tmp_path / "cm.png"
    plot_confusion(report, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------- CLI


def test_cli_train_reproduces_from_report(tmp_path: Path) -> None:
    rows = synthetic_rows(300, seed=3)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    write_dataset(a, rows[:150])
    write_dataset(b, rows[150:])
    out, rep, png = tmp_path / "nav.npz", tmp_path / "nav.json", tmp_path / "nav.png"
    argv = [str(a), str(b), "--out", str(out), "--report", str(rep), "--png", str(png),
            "--seed", "4", "--hidden", "8,4", "--max-iter", "150", "--activations", "tanh",
            "--solvers", "adam,sgd"]
    proc = subprocess.run([sys.executable, "-m", "topnav", "train", *argv],
                          capture_output=True, text=True, check=False, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "[1/2]" in proc.stderr and "[2/2]" in proc.stderr
    assert "weighted F1" in proc.stdout
    report = json.loads(rep.read_text())
    assert len(report["grid"]) == 2 and report["seed"] == 4
    assert [d["path"] for d in report["data"]] == [str(a), str(b)]
    assert all(len(d["sha256"]) == 64 for d in report["data"])
    assert png.read_bytes()[:4] == b"\x89PNG"
    model = PolicyMLP.load(out)

    words = shlex.split(report["command"])
    assert words[:2] == ["topnav", "train"]
    out2, rep2 = tmp_path / "again.npz", tmp_path / "again.json"
    words[words.index("--out") + 1] = str(out2)
    words[words.index("--report") + 1] = str(rep2)
    words.remove("--png")
    words.remove(str(png))
    proc = subprocess.run([sys.executable, "-m", "topnav", *words[1:]], capture_output=True,
                          text=True, check=False, timeout=300)
    assert proc.returncode == 0, proc.stderr
    again = PolicyMLP.load(out2)
    assert all(np.array_equal(w1, w2) for w1, w2 in zip(model.weights, again.weights,
                                                          strict=True))
    assert json.loads(rep2.read_text())["grid"][0]["weighted_f1"] == report["grid"][0][
        "weighted_f1"]


def test_cli_train_bad_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n")
    proc = subprocess.run([sys.executable, "-m", "topnav", "train", str(bad), "--out",
                           str(tmp_path / "m.npz"), "--report", str(tmp_path / "r.json")],
                          capture_output=True, text=True, check=False, timeout=120)
    assert proc.returncode == 2
    assert "bad.csv" in proc.stderr and "missing column" in proc.stderr
    assert not (tmp_path / "m.npz").exists()
