"""Places with several views: what a map learns from its runs as the place changes.

A map's node is a *place*. Its first view is the teach keyframe; a run on a later day may
add others (experiences, as VT&R3's multi-experience localization and Churchill and Newman's
experience-based navigation keep them): a frame where the place was recognised only weakly,
but whose pose was confirmed, is kept as a new view of that place. View ids number the teach
keyframes first (view i is place i's teach keyframe) and the learned views after them, so a
map without learned views has one view per place and behaves as before.

- **Which view** (:meth:`Views.best`): the place's view whose embedding is most like the
  frame's. Localization (A4) ranks places by it and registers each against that view; the
  similarity test of A5 takes it, and registration follows it.
- **What is worth a view** (:func:`worth_a_view`): on the way, the registration to the
  place's view is ok with at least ``CONFIRM_INLIERS`` inliers (the pose is confirmed) and
  the robot stands within ``NEAR_PLACE_M`` of it, yet the similarity is below
  ``LEARN_SIMILARITY`` or the inliers below ``LEARN_INLIERS``: recognised weakly. The robot
  must also look the way the view does, within ``NEAR_PLACE_DEG`` (one turn step): a view
  of another heading is another viewpoint, not the place changed. Of a run's
  candidates for one place, the one nearest the place becomes the view (:func:`learn`).
- **Bounds**: at most ``MAX_VIEWS_PER_PLACE`` views per place (the teach keyframe and three
  learned), and learned views in all at most ``MAX_LEARNED_PER_TEACH`` times the teach
  keyframes; the least recently matched learned view goes first (a view is matched in a
  run when it was the view the robot reached its place by). Teach keyframes never go.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from topnav.mapping.memory import VisualMemory

MAX_VIEWS_PER_PLACE = 4
MAX_LEARNED_PER_TEACH = 1.0
LEARN_SIMILARITY = 0.9
LEARN_INLIERS = 120
CONFIRM_INLIERS = 40
NEAR_PLACE_M = 0.3
NEAR_PLACE_DEG = 10.0


@dataclass(frozen=True)
class Views:
    """Every view of a map's ``places``: ``place_of[v]`` is view v's place (views 0..places-1
    are the teach keyframes, one per place) and ``embeddings[v]`` its embedding."""

    places: int
    place_of: np.ndarray
    embeddings: np.ndarray

    def __post_init__(self) -> None:
        place_of = np.asarray(self.place_of, np.int64)
        emb = np.asarray(self.embeddings, np.float32)
        if emb.ndim != 2 or len(emb) != len(place_of) or len(place_of) < self.places:
            raise ValueError(f"views: {len(place_of)} places for {emb.shape} embeddings and "
                             f"{self.places} places")
        if not np.array_equal(place_of[:self.places], np.arange(self.places)):
            raise ValueError("views: the first views must be the places' teach keyframes")
        if len(place_of) and (place_of.min() < 0 or place_of.max() >= self.places):
            raise ValueError(f"views: a view's place outside 0..{self.places - 1}")
        object.__setattr__(self, "place_of", place_of)
        object.__setattr__(self, "embeddings", emb)

    @classmethod
    def of_map(cls, embeddings: np.ndarray, learned_places: Sequence[int] | None = None,
               learned_embeddings: np.ndarray | None = None) -> Views:
        """The teach keyframes' ``embeddings`` (one per place) and the learned views (None:
        none)."""
        emb = np.asarray(embeddings, np.float32)
        if learned_places is None or learned_embeddings is None:
            learned_places, learned_embeddings = (), np.zeros((0, emb.shape[1]), np.float32)
        extra = np.asarray(learned_embeddings, np.float32).reshape(-1, emb.shape[1])
        return cls(len(emb), np.concatenate([np.arange(len(emb)),
                                             np.asarray(learned_places, np.int64)]),
                   np.concatenate([emb, extra]))

    def __len__(self) -> int:
        return len(self.place_of)

    def of(self, place: int) -> np.ndarray:
        """The views of ``place``, its teach keyframe first."""
        return np.flatnonzero(self.place_of == place)

    def best(self, embedding: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per place, the view most like ``embedding`` (cosine; ties to the lowest id) and
        that cosine: two arrays of ``places`` entries."""
        from topnav.perception.embedding import cosine_similarity

        sims = np.atleast_1d(cosine_similarity(self.embeddings, np.asarray(embedding).reshape(-1)))
        best = np.full(self.places, -np.inf)
        view = np.arange(self.places)
        for v in range(len(sims)):
            p = self.place_of[v]
            if sims[v] > best[p]:
                best[p], view[p] = sims[v], v
        return view, best.astype(np.float64)

    def best_view(self, place: int, embedding: np.ndarray | None) -> int:
        """``place``'s view most like ``embedding`` (its teach keyframe without one)."""
        views = self.of(place)
        if embedding is None or len(views) == 1:
            return int(views[0])
        return int(self.best(embedding)[0][place])

    def place_embeddings(self, embedding: np.ndarray) -> np.ndarray:
        """Per place, the embedding of its view most like ``embedding``: what localization
        ranks the places by."""
        return self.embeddings[self.best(embedding)[0]]


def worth_a_view(ok: bool, inliers: int, similarity: float, distance_m: float,
                 turn_deg: float = 0.0) -> bool:
    """Whether a frame on the way to a place is kept as a candidate view of it (module
    text): the pose confirmed near the place and its heading, the place recognised only
    weakly."""
    return (bool(ok) and inliers >= CONFIRM_INLIERS and distance_m <= NEAR_PLACE_M
            and abs(turn_deg) <= NEAR_PLACE_DEG
            and (similarity < LEARN_SIMILARITY or inliers < LEARN_INLIERS))


@dataclass(frozen=True)
class Candidate:
    """A frame of a run worth a view of ``place``: its ``seq``, similarity, inliers,
    distance to the place, and its pose in the place's teach keyframe frame (``T_place``,
    4 x 4: T_key_obs, the registration the planner followed)."""

    place: int
    seq: int
    similarity: float
    inliers: int
    distance_m: float
    T_place: np.ndarray | None = None


def chosen(candidates: Iterable[Candidate]) -> dict[int, Candidate]:
    """Per place, the run's candidate nearest the place (then the least similar)."""
    out: dict[int, Candidate] = {}
    for c in candidates:
        best = out.get(c.place)
        if best is None or (c.distance_m, c.similarity) < (best.distance_m, best.similarity):
            out[c.place] = c
    return out


def learn(teach: VisualMemory, learned: VisualMemory | None,
          new: Mapping[int, dict[str, Any]], matched: Iterable[int], run: int
          ) -> tuple[VisualMemory | None, dict[str, Any]]:
    """The learned views after ``run``: ``learned`` (a memory whose ``meta`` holds each view's
    ``places``, ``added`` and ``last_matched`` run and ``T_place``, its pose in its place's
    teach keyframe frame as 16 numbers; None: none yet) with the views ``matched`` in this
    run (view ids, teach keyframes first) marked, and ``new`` added: place -> a frame's
    ``rgb``, ``depth``, ``embedding``, ``T_place`` (4 x 4) and ``pose_gt`` (None where not
    known). Bounded as the module text says. Returns the new memory (None: no learned view)
    and what changed."""
    places = len(teach)
    views: list[dict[str, Any]] = []
    if learned is not None:
        for k in range(len(learned)):
            views.append({"place": int(learned.meta["places"][k]),
                          "added": int(learned.meta["added"][k]),
                          "last_matched": int(learned.meta["last_matched"][k]),
                          "T_place": list(learned.meta["T_place"][k]),
                          "rgb": learned.rgb[k], "depth": learned.depth[k],
                          "embedding": learned.embeddings[k],
                          "pose_gt": None if learned.poses_gt is None else learned.poses_gt[k]})
    for v in matched:
        if v >= places and v - places < len(views):
            views[v - places]["last_matched"] = run
    for place, frame in sorted(new.items()):
        if not 0 <= place < places:
            raise ValueError(f"learn: place {place} is not in the map (0..{places - 1})")
        views.append({"place": int(place), "added": run, "last_matched": run,
                      "rgb": np.asarray(frame["rgb"], np.uint8),
                      "depth": np.asarray(frame["depth"], np.float32),
                      "embedding": np.asarray(frame["embedding"], np.float32),
                      "T_place": [float(v) for v in
                                  np.asarray(frame["T_place"], np.float64).reshape(16)],
                      "pose_gt": frame.get("pose_gt")})
    dropped = 0

    def drop_oldest(among: list[dict[str, Any]]) -> None:
        nonlocal dropped
        oldest = min(among, key=lambda w: (w["last_matched"], w["added"]))
        views.remove(oldest)
        dropped += 1

    for place in sorted({w["place"] for w in views}):
        while sum(w["place"] == place for w in views) > MAX_VIEWS_PER_PLACE - 1:
            drop_oldest([w for w in views if w["place"] == place])
    while len(views) > int(MAX_LEARNED_PER_TEACH * places):
        drop_oldest(views)
    report = {"added": len(new), "dropped": dropped, "learned_views": len(views)}
    if not views:
        return None, report
    gt = all(w["pose_gt"] is not None for w in views)
    memory = VisualMemory(
        rgb=np.stack([w["rgb"] for w in views]), depth=np.stack([w["depth"] for w in views]),
        K_cam=teach.K_cam, embeddings=np.stack([w["embedding"] for w in views]),
        frame_indices=np.arange(len(views)),
        poses_gt=np.stack([np.asarray(w["pose_gt"], float) for w in views]) if gt else None,
        meta={"embedder": teach.meta.get("embedder"),
              "places": [w["place"] for w in views], "added": [w["added"] for w in views],
              "last_matched": [w["last_matched"] for w in views],
              "T_place": [w["T_place"] for w in views]})
    return memory, report
