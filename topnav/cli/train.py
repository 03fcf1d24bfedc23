"""`topnav train`: train and select the MLP navigator from retraced-path CSVs (paper 5.2.1).

    topnav train data/*.csv --out models/navigator.npz --report models/navigator.json \
        [--seed S] [--png models/navigator_confusion.png]

Progress (one line per grid point) goes to stderr; the chosen configuration and its weighted
F1 go to stdout. The report (JSON) holds every grid point, the chosen model's per-class
scores and confusion matrix, the data files with their SHA-256 and the command that
reproduces the run (every option written out, so that it does not depend on defaults).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from topnav.cli.common import add_progress_args, progress_of
from topnav.params import (
    MLP_ACTIVATIONS,
    MLP_HIDDEN,
    MLP_MAX_ITER,
    MLP_SOLVERS,
    MLP_TEST_FRACTION,
)


def _csv_list(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return items


def _int_list(text: str) -> list[int]:
    try:
        values = [int(t) for t in _csv_list(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 100,50, got {text!r}") from None
    if any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"layer sizes must be >= 1, got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="topnav train",
        description="Train the MLP navigator on retraced-path CSVs and export the best model.")
    parser.add_argument("data", nargs="+", help="CSV files (x,y,z,q0..q3,rmse,action,memory_index)")
    parser.add_argument("--out", required=True, help="model file to write (.npz)")
    parser.add_argument("--report", required=True, help="training report to write (.json)")
    parser.add_argument("--png", default=None, help="confusion matrix image to write (.png)")
    parser.add_argument("--seed", type=int, default=0, help="split and MLP seed (default 0)")
    parser.add_argument("--hidden", type=_int_list, default=list(MLP_HIDDEN),
                        help="hidden layer sizes (default %(default)s)")
    parser.add_argument("--max-iter", type=int, default=MLP_MAX_ITER,
                        help="MLP max_iter (default %(default)s)")
    parser.add_argument("--activations", type=_csv_list, default=list(MLP_ACTIVATIONS),
                        help="activation grid (default tanh,relu)")
    parser.add_argument("--solvers", type=_csv_list, default=list(MLP_SOLVERS),
                        help="solver grid (default adam,sgd)")
    parser.add_argument("--test-fraction", type=float, default=MLP_TEST_FRACTION,
                        help="test split fraction (default %(default)s)")
    add_progress_args(parser)
    return parser


def reproduce_command(args: argparse.Namespace) -> str:
    """The full command line of this run, every option explicit."""
    words = ["topnav", "train", *args.data, "--out", args.out, "--report", args.report]
    if args.png:
        words += ["--png", args.png]
    words += ["--seed", str(args.seed), "--hidden", ",".join(map(str, args.hidden)),
              "--max-iter", str(args.max_iter), "--activations", ",".join(args.activations),
              "--solvers", ",".join(args.solvers), "--test-fraction", repr(args.test_fraction)]
    return shlex.join(words)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from topnav.files import atomic_write_bytes, sha256_file
    from topnav.navigation.policy import DatasetError, load_dataset, plot_confusion, train_policy

    try:
        X, y = load_dataset(args.data)
    except DatasetError as exc:
        print(f"topnav train: {exc}", file=sys.stderr)
        return 2
    progress = progress_of(args)
    progress(f"topnav train: {len(y)} rows from {len(args.data)} file(s)")
    with progress.bar("train: grid", total=len(args.activations) * len(args.solvers),
                      unit="config") as bar:

        def trained(done: int, total: int, entry: dict) -> None:
            progress(f"  [{done}/{total}] {entry['activation']:>8} + {entry['solver']:<4}  "
                     f"weighted F1 {entry['weighted_f1']:.4f}  accuracy "
                     f"{entry['accuracy']:.4f}  {entry['n_iter']} iter  {entry['train_s']:.1f} s")
            bar.update()

        try:
            model, report = train_policy(
                X, y, seed=args.seed, hidden=args.hidden, max_iter=args.max_iter,
                activations=args.activations, solvers=args.solvers,
                test_fraction=args.test_fraction, progress=trained, sources=args.data,
                command=reproduce_command(args))
        except ValueError as exc:
            print(f"topnav train: {exc}", file=sys.stderr)
            return 2
    model.save(args.out)
    report["model"] = {"path": args.out, "sha256": sha256_file(args.out),
                       "classes": list(model.classes)}
    atomic_write_bytes(Path(args.report),
                        (json.dumps(report, indent=2, sort_keys=False) + "\n").encode())
    if args.png:
        plot_confusion(report, args.png)
    chosen = report["chosen"]
    n_test = sum(report["class_counts"]["test"].values())
    written = f"model {args.out}, report {args.report}" + (f", png {args.png}" if args.png else "")
    print(f"chosen {chosen['activation']} + {chosen['solver']}: weighted F1 "
          f"{chosen['weighted_f1']:.4f} on {n_test} test rows; {written}")
    return 0
