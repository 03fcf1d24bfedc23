"""Every scene by its reference: a built-in scene's name (scenes.py) or a scanned room's
folder (scan.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from topnav.params import HFOV_DEG
from topnav.sim.days import day_of
from topnav.sim.scan import is_scan_folder, load_scan
from topnav.sim.scenes import BUILDERS, SCENES, SceneSpec, make_route
from topnav.sim.world import Env


def build_scene(name: str, seed: int = 0, day: int = 0) -> SceneSpec:
    """The scene ``name`` for ``seed`` as it stands on ``day`` (topnav.sim.days; 0: the teach
    day): one of SCENES, or the folder of a scanned room (see topnav.sim.scan; every seed
    gives the same room). Unknown names raise ValueError listing SCENES; a folder that is
    not a scan raises topnav.sim.scan.ScanError (a ValueError)."""
    return day_of(_teach_scene(name, seed), day)[0]


def _teach_scene(name: str, seed: int) -> SceneSpec:
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"scene seed {seed!r}: expected a non-negative integer")
    if name in BUILDERS:
        return BUILDERS[name](int(seed))
    if is_scan_folder(name):
        scan = load_scan(name)
        routes = [make_route(r, list(points)) for r, points in scan.routes.items()]
        return SceneSpec(scan.name, int(seed), (), {r.name: r for r in routes}, scan.height_m,
                         scan.bounds, scan.mesh, scan.occupancy)
    raise ValueError(f"unknown scene {name!r}: expected one of {', '.join(SCENES)}, or a "
                     "scanned room's folder")


def scene_name(ref: str) -> str:
    """The name of the scene ``ref`` names: a built-in scene's own, a scan's folder's."""
    return ref if ref in BUILDERS else Path(ref).name


def make_env(name: str, seed: int = 0, renderer: str = "tiny",
             hfov_deg: float = HFOV_DEG, day: int = 0) -> Env:
    """The scene ``name`` (one of SCENES, or a scanned room's folder) built from ``seed`` as
    it stands on ``day`` (its furniture, light and camera; topnav.sim.days), seen by a
    camera of ``hfov_deg`` horizontal field of view; unknown name -> ValueError."""
    spec, conditions = day_of(_teach_scene(name, seed), day)
    return Env(spec, renderer, hfov_deg, conditions)
