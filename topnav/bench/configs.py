"""Perception configurations for the benches that compare them side by side.

A configuration is a feature backend with how its network runs (``runtime``, ``precision``,
``max_keypoints``; see :mod:`topnav.perception.inference`) and LightGlue's early stop
(``depth_confidence``, -1: none). ``--backend``, ``--runtime``, ``--precision``,
``--max-keypoints`` and ``--depth-confidence`` take comma-separated lists; the configurations
are every combination (an OpenCV backend has no runtime, precision or LightGlue, so it appears
once per keypoint count), or, with ``--config`` (repeatable), exactly the ones named:
``--config sift --config disk+lightglue,runtime=torch,max_keypoints=512``. 0 keypoints, 0
confidence and ``auto`` mean the backend's defaults (``topnav.perception.backends.DEFAULTS``).
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass
from typing import Any

from topnav.perception.backends import (
    AUTO,
    BACKENDS,
    DEFAULT_BACKEND,
    LEARNED,
    backend_settings,
    resolve_backend,
)
from topnav.perception.inference import PRECISIONS, RUNTIMES


@dataclass(frozen=True)
class Config:
    backend: str = DEFAULT_BACKEND
    runtime: str = "auto"
    precision: str = "auto"
    max_keypoints: int = 0
    depth_confidence: float = 0.0

    @property
    def label(self) -> str:
        resolved = resolve_backend(self.backend)
        parts = [f"auto: {resolved}" if self.backend == AUTO else self.backend]
        if resolved in LEARNED:
            parts += [self.runtime, self.precision]
        if self.max_keypoints:
            parts.append(f"{self.max_keypoints} kp")
        if self.depth_confidence:
            parts.append(f"dc {self.depth_confidence:g}")
        return " ".join(parts)

    def backend_config(self) -> dict[str, Any]:
        """The settings :func:`topnav.perception.backends.make_backend` takes for this
        configuration."""
        return backend_settings(self.backend, self.runtime, self.precision, self.max_keypoints,
                                depth_confidence=self.depth_confidence)

    def as_dict(self) -> dict[str, Any]:
        """The fields (which are also the registration operator's parameters), and the label."""
        return {"label": self.label, **asdict(self)}


def add_config_args(parser: argparse.ArgumentParser, backends: str = DEFAULT_BACKEND) -> None:
    parser.add_argument("--backend", "--backends", dest="backend", default=backends,
                        help=f"comma-separated feature backends, of {AUTO} (the one this "
                             f"machine gets), {', '.join(BACKENDS)}")
    parser.add_argument("--runtime", default="auto",
                        help=f"comma-separated runtimes, of {', '.join(RUNTIMES)}")
    parser.add_argument("--precision", default="auto",
                        help=f"comma-separated precisions, of {', '.join(PRECISIONS)}")
    parser.add_argument("--max-keypoints", default="0",
                        help="comma-separated keypoint budgets (0: the backend's default)")
    parser.add_argument("--depth-confidence", default="0",
                        help="comma-separated LightGlue early-stop confidences (-1: none, 0: "
                             "the backend's default)")
    parser.add_argument("--config", action="append", default=[], metavar="SPEC",
                        help="one configuration, BACKEND[,runtime=R][,precision=P]"
                             "[,max_keypoints=N][,depth_confidence=C] (repeatable; replaces "
                             "the combinations)")


def parse_config(text: str) -> Config:
    """``"disk+lightglue,runtime=torch,max_keypoints=512"`` -> a Config; ValueError naming the
    part that is wrong."""
    backend, *settings = [part.strip() for part in text.split(",")]
    if backend not in (AUTO, *BACKENDS):
        raise ValueError(f"--config {text!r}: backend {backend!r} is not one of "
                         f"{AUTO}, {', '.join(BACKENDS)}")
    values: dict[str, Any] = {}
    allowed = {"runtime": RUNTIMES, "precision": PRECISIONS, "max_keypoints": None,
               "depth_confidence": None}
    for setting in settings:
        key, _, value = setting.partition("=")
        if key not in allowed or not value:
            raise ValueError(f"--config {text!r}: {setting!r} is not KEY=VALUE with KEY one of "
                             f"{', '.join(allowed)}")
        choices = allowed[key]
        if choices is None:
            try:
                values[key] = _number(key, value)
            except ValueError as exc:
                raise ValueError(f"--config {text!r}: {exc}") from None
        elif value not in choices:
            raise ValueError(f"--config {text!r}: {key} {value!r}: expected one of "
                             f"{', '.join(choices)}")
        else:
            values[key] = value
    config = Config(backend, **values)
    try:
        config.backend_config()
    except ValueError as exc:
        raise ValueError(f"--config {text!r}: {exc}") from None
    return config


def _number(key: str, value: str) -> int | float:
    """``max_keypoints`` (a whole number, 0 or more) or ``depth_confidence`` (what
    :func:`topnav.perception.backends.backend_settings` takes) from its text; ValueError naming
    it."""
    kind = int if key == "max_keypoints" else float
    try:
        number = kind(value)
    except ValueError:
        raise ValueError(f"{key} {value!r}: expected a "
                         f"{'whole number' if kind is int else 'number'}") from None
    if kind is int and number < 0:
        raise ValueError(f"{key} {value!r}: expected 0 or more")
    if kind is float:
        backend_settings(LEARNED[0], depth_confidence=number)  # its range, checked once
    return number


def _items(parser: argparse.ArgumentParser, option: str, text: str,
           allowed: tuple[str, ...] | None) -> list[str]:
    items = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in items if allowed is not None and s not in allowed]
    if not items or bad:
        parser.error(f"{option} {text!r}: expected a comma-separated list of "
                     f"{', '.join(allowed) if allowed else 'values'}")
    return items


def configs_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace,
                      first: Config | None = None) -> list[Config]:
    """Every combination the arguments name (or the ``--config`` ones), without repeats;
    ``first`` (when given) leads, as the reference the others are compared with."""
    out: list[Config] = [first] if first is not None else []
    if args.config:
        for text in args.config:
            try:
                config = parse_config(text)
            except ValueError as exc:
                parser.error(str(exc))
            if config not in out:
                out.append(config)
        return out
    numbers = {}
    for key, option, text in (("max_keypoints", "--max-keypoints", args.max_keypoints),
                              ("depth_confidence", "--depth-confidence", args.depth_confidence)):
        try:
            numbers[key] = [_number(key, v) for v in _items(parser, option, text, None)]
        except ValueError as exc:
            parser.error(f"{option} {text!r}: {exc}")
    counts, confidences = numbers["max_keypoints"], numbers["depth_confidence"]
    for backend in _items(parser, "--backend", args.backend, (AUTO, *BACKENDS)):
        learned = resolve_backend(backend) in LEARNED
        for runtime in _items(parser, "--runtime", args.runtime, RUNTIMES) if learned else ["auto"]:
            for precision in (_items(parser, "--precision", args.precision, PRECISIONS)
                              if learned else ["auto"]):
                for count in counts:
                    for confidence in confidences if learned else [0.0]:
                        config = Config(backend, runtime, precision, count, confidence)
                        if config not in out:
                            out.append(config)
    return out
