"""Localization and initial positioning (paper section 4.3.1, Algorithm A4).

Given the relative pose of the current observation to each keyframe (``T_key_obs``, see
topnav.perception.geometry), the robot is placed at the closest *frontal* keyframe:

- only registrations with ``ok`` count (a failed one carries no pose);
- frontal: the keyframe lies in front of the robot, ``ahead > min_ahead_m``. Algorithm A4 tests
  ``t_z > 0`` (the text of 4.3.1 says ``t_z > eps_z``); our ``ahead`` is the z of the
  keyframe's offset seen from the robot (``-R.T @ t``), which is what "in front of the agent"
  means for ``T_key_obs``. The default ``min_ahead_m = 0`` follows A4, with one
  addition: a keyframe within ``on_keyframe_m`` (half a step) of the robot counts whatever
  its ``ahead``, since a robot standing on a keyframe sees it at ``ahead`` ~ 0 with a sign left
  to registration noise, and must still localize to it (a repeat starts on the first
  keyframe); ``on_keyframe_m=0`` is A4's literal test;
- beyond A4, a ``max_lateral_ratio`` (the mission passes A3's ``eps_lateral``) also asks
  the unicycle's limit of the map's edges, with one step of slack:
  ``lateral <= max_lateral_ratio * ahead + d_step``. A keyframe beside the robot is not one
  it can drive to while keeping its view (the robot must turn towards it, away from what the
  keyframe saw), and the navigator's MLP never learned such poses: from a kidnapped start it
  turned towards a keyframe 0.57 m to its left (0.10 m ahead) until registration failed,
  then finished on a wrong pose 0.58 m from the goal. Within a step sideways, turning
  towards the keyframe reaches it (0.15 m beside, 0.17 m ahead: followed to the goal);
- cost ``C = |t| / d_step + angle / theta_step`` with ``|t|`` the translation's norm (the same
  for ``t`` and ``-R.T @ t``) and ``angle`` the relative rotation's angle, both angles in
  degrees. A4 writes ``|yaw|``, which is the same angle for a robot on a plane; a hand-held or
  tilting camera also pitches and rolls, and a keyframe seen 12 deg off in pitch is as far
  in view as one 12 deg off in yaw (on 7-Scenes' RedKitchen second pass, `topnav bench
  relocalize`: 59 of 67 revisiting frames localized correctly with the angle, 57 with yaw);
- minimal cost wins; ties (within 1e-9) go to the lowest keyframe index.

Beyond A4, a robot is also *placed* at a keyframe it has passed (:func:`placements`): one
whose registration is ok but which lies behind it or beside it, not ahead. A4's frontal test
is what the robot can drive to; where it stands is another question, and a second pass that
overtakes the keyframes of the first (a hand-held camera, a robot kidnapped past a keyframe)
stands past the very keyframes it sees best: measured on a real second pass (7-Scenes'
RedKitchen), the frontal test left 50 of 81 frames with no keyframe at all, though none of
their registrations failed. A passed keyframe is where the robot is, and navigation goes on
from the next keyframe of its path (topnav.navigation.mission). It costs as a frontal one
does, with the same unicycle limit mirrored: ``lateral <= max_lateral_ratio * |ahead| +
d_step``, else ``beside_cost`` more.

Algorithm A4 registers the observation against every keyframe, which grows with the map.
:func:`candidate_keyframes` is the default's shortcut: only the ``k`` keyframes most similar
to the observation by embedding (cosine) are registered, so the cost stays flat however
many traversals the map holds; ``k=0`` (paper mode) keeps them all.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from topnav.params import D_STEP_M, EPS_LATERAL, THETA_STEP_DEG
from topnav.perception.geometry import rotation_angle_deg

TIE = 1e-9  # costs this close are a tie (A4: the lowest index wins)
ON_KEYFRAME_M = D_STEP_M / 2
# Keyframes registered per localization in the default mode: `topnav bench localize` picks it.
LOCALIZE_TOP_K = 6
# A localization this cheap (cost C below: about 1 m and 40 deg) is taken at once; a dearer
# one only after looking around (topnav.navigation.mission): from a kidnapped start the cheapest
# frontal keyframe at the first heading is often metres away, and one near the robot
# lies behind it.
LOCALIZE_ACCEPT_COST = 8.0


def candidate_keyframes(
    embedding: np.ndarray,
    keyframe_embeddings: np.ndarray,
    k: int = LOCALIZE_TOP_K,
    exclude: Sequence[int] = (),
) -> list[int]:
    """The keyframes to register for localization, sorted by index.

    The ``k`` most similar to ``embedding`` by cosine (ties to the lower index, so that
    duplicated keyframes keep A4's lowest-index rule), or all when ``k <= 0`` or the map
    is no larger; ``exclude`` (keyframes known to fail, e.g. the one just given up on)
    never counts.
    """
    from topnav.perception.embedding import cosine_similarity

    emb = np.asarray(keyframe_embeddings)
    if emb.ndim != 2 or len(emb) == 0:
        raise ValueError(f"keyframe_embeddings must be (N, D) with N >= 1, got {emb.shape}")
    keep = np.ones(len(emb), bool)
    keep[[i for i in exclude if 0 <= i < len(emb)]] = False
    ids = np.flatnonzero(keep)
    if k <= 0 or len(ids) <= k:
        return [int(i) for i in ids]
    sims = np.atleast_1d(cosine_similarity(emb[ids], embedding))
    order = np.lexsort((ids, -sims))  # most similar first, then lowest index
    return sorted(int(i) for i in ids[order[:k]])


def _items(poses: Mapping[int, Any] | Sequence[Any]) -> list[tuple[int, Any]]:
    if isinstance(poses, Mapping):
        return sorted((int(k), v) for k, v in poses.items())
    return list(enumerate(poses))


def _cost(pose: Any, d_step_m: float, theta_step_deg: float) -> float:
    """A4's cost of an ok registration: steps of translation plus steps of rotation."""
    norm = float(np.linalg.norm(np.asarray(pose.t, dtype=np.float64)))
    return norm / d_step_m + rotation_angle_deg(np.asarray(pose.R)) / theta_step_deg


def _on_keyframe(pose: Any, on_keyframe_m: float) -> bool:
    return float(np.linalg.norm(np.asarray(pose.t, dtype=np.float64))) <= on_keyframe_m


def _within_limit(pose: Any, ahead: float, max_lateral_ratio: float | None,
                  d_step_m: float) -> bool:
    """The unicycle limit with one step of slack, for a keyframe ``ahead`` m in front."""
    return max_lateral_ratio is None or pose.lateral <= max_lateral_ratio * ahead + d_step_m


def _frontal(pose: Any, d_step_m: float, min_ahead_m: float, on_keyframe_m: float,
             max_lateral_ratio: float | None) -> bool:
    """A4's test with the module text's additions: on the keyframe, or ahead of the robot
    (within the unicycle limit when one is given)."""
    return _on_keyframe(pose, on_keyframe_m) or (
        pose.ahead > min_ahead_m and _within_limit(pose, pose.ahead, max_lateral_ratio, d_step_m))


def _registered(poses: Mapping[int, Any] | Sequence[Any], d_step_m: float,
                theta_step_deg: float) -> list[tuple[int, Any, float]]:
    """(index, pose, cost) of every ok registration with a finite cost, in index order."""
    if d_step_m <= 0 or theta_step_deg <= 0:
        raise ValueError(f"d_step_m and theta_step_deg must be positive, got {d_step_m}, "
                         f"{theta_step_deg}")
    found = []
    for index, pose in _items(poses):
        if pose is not None and pose.ok:
            cost = _cost(pose, d_step_m, theta_step_deg)
            if math.isfinite(cost):
                found.append((index, pose, cost))
    return found


def localization_costs(
    poses: Mapping[int, Any] | Sequence[Any],
    d_step_m: float = D_STEP_M,
    theta_step_deg: float = THETA_STEP_DEG,
    min_ahead_m: float = 0.0,
    on_keyframe_m: float = ON_KEYFRAME_M,
    max_lateral_ratio: float | None = None,
) -> dict[int, float]:
    """Cost C per frontal keyframe with an ok registration, keyed by keyframe index.

    ``poses`` maps keyframe index -> RelativePose (``ok``, ``R``, ``t``, ``ahead``, ``lateral``),
    or is a sequence indexed by keyframe; ``None`` entries (not registered) are skipped.
    """
    return {index: cost for index, pose, cost in _registered(poses, d_step_m, theta_step_deg)
            if _frontal(pose, d_step_m, min_ahead_m, on_keyframe_m, max_lateral_ratio)}


def localize(
    poses: Mapping[int, Any] | Sequence[Any],
    d_step_m: float = D_STEP_M,
    theta_step_deg: float = THETA_STEP_DEG,
    min_ahead_m: float = 0.0,
    on_keyframe_m: float = ON_KEYFRAME_M,
    max_lateral_ratio: float | None = None,
) -> int | None:
    """Index of the keyframe with minimal cost (ties: lowest index); None if none is frontal."""
    ranked = by_cost(localization_costs(poses, d_step_m, theta_step_deg, min_ahead_m,
                                        on_keyframe_m, max_lateral_ratio))
    return ranked[0] if ranked else None


def by_cost(costs: Mapping[int, float]) -> list[int]:
    """Keyframes from the cheapest on, with A4's tie rule at each place: costs within
    ``TIE`` of the cheapest left count as equal and go to the lowest index."""
    left = dict(costs)
    order = []
    while left:
        best = min(left.values())
        node = min(k for k, c in left.items() if c <= best + TIE)
        order.append(node)
        del left[node]
    return order


@dataclass(frozen=True)
class Placement:
    """Where a frame places the robot: at ``keyframe``, for A4's ``cost`` (with the unicycle
    limit's surcharge); ``passed``: the keyframe lies behind or beside the robot, not ahead,
    so navigation goes on from the next keyframe of its path."""

    keyframe: int
    cost: float
    passed: bool


def placements(
    poses: Mapping[int, Any] | Sequence[Any],
    max_lateral_ratio: float | None = EPS_LATERAL,
    beside_cost: float = LOCALIZE_ACCEPT_COST,
    d_step_m: float = D_STEP_M,
    theta_step_deg: float = THETA_STEP_DEG,
) -> list[Placement]:
    """Every keyframe with an ok registration as a placement, cheapest first (A4's tie rule):
    frontal ones as A4 has them, passed ones (see the module text) beside them; a keyframe
    beyond the unicycle limit (``max_lateral_ratio``, ahead or mirrored behind; None: no
    limit) costs ``beside_cost`` more."""
    costs, passed = {}, set()
    for index, pose, cost in _registered(poses, d_step_m, theta_step_deg):
        on_it = _on_keyframe(pose, ON_KEYFRAME_M)
        if not (on_it or pose.ahead > 0.0):
            passed.add(index)
        # The unicycle limit holds mirrored for a keyframe behind: abs(ahead).
        drivable = on_it or _within_limit(pose, abs(pose.ahead), max_lateral_ratio, d_step_m)
        costs[index] = cost if drivable else cost + beside_cost
    return [Placement(k, costs[k], k in passed) for k in by_cost(costs)]


def place(poses: Mapping[int, Any] | Sequence[Any], **options: Any) -> Placement | None:
    """The cheapest of :func:`placements` (None: no ok registration)."""
    ranked = placements(poses, **options)
    return ranked[0] if ranked else None
