"""The pybullet world: a unicycle agent with an RGB-D camera in one of the scenes.

Motion is kinematic and exact (``forward`` = D_STEP_M along the heading, turns =
THETA_STEP_DEG); collisions are checked in 2D, analytically, between the agent
disc and the footprints of walls, furniture and obstacles. pybullet only renders:
one DIRECT client per Env, TinyRenderer unless EGL is asked for.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

from topnav.files import atomic_write_bytes
from topnav.params import ALL_ACTIONS, D_STEP_M, HFOV_DEG, IMAGE_SIZE, THETA_STEP_RAD
from topnav.sim.days import TEACH_DAY, Day, respond
from topnav.sim.scenes import Part, Route, SceneSpec, disc_clearance, footprint_array
from topnav.sim.textures import cache_dir, rng_for, texture_file


def _import_pybullet() -> ModuleType:
    """pybullet prints its build time on import: keep it out of people's output (commands
    print one line for a mistake) and out of `--json` output."""
    import ctypes
    import os
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        with open(os.devnull, "w") as null:
            for fd in saved:
                os.dup2(null.fileno(), fd)
            import pybullet
            ctypes.CDLL(None).fflush(None)  # C stdio may still hold it in a buffer
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
    return pybullet


p = _import_pybullet()

CAMERA_HEIGHT_M = 1.0
AGENT_RADIUS_M = 0.2
NEAR_M = 0.05
FAR_M = 40.0  # beyond the longest view across the castle
SWEEP_POINTS = 5  # collision checks along one forward step (every 5 cm)
PANEL_M = 1.5  # largest side of one rendered quad
# TinyRenderer drops a triangle with a vertex exactly in the camera's image plane
# (z_cam = 0), and the agent often stands at round coordinates in line with round
# corners. Rendered vertices are therefore moved off round coordinates: panel cuts by
# CUT_SHIFT_M, every vertex by _RENDER_SHIFT (a tenth of a millimetre, far below a pixel;
# collision footprints are not moved).
CUT_SHIFT_M = 0.0123
_RENDER_SHIFT = np.array([1.234e-4, 0.789e-4, 0.0])
# Scene edits (apply_scene_edits): an obstacle is a size x size x OBSTACLE_HEIGHT_M box, a
# change a size x CHANGE_DEPTH_M x CHANGE_HEIGHT_M panel, tall enough to fill a view.
OBSTACLE_SIZE_M = 0.4
OBSTACLE_HEIGHT_M = 0.8
CHANGE_SIZE_M = 1.0
CHANGE_DEPTH_M = 0.3
CHANGE_HEIGHT_M = 2.0
DEFAULT_LIGHT = {"direction": (0.4, -0.3, 1.0), "ambient": 0.6, "diffuse": 0.35,
                 "specular": 0.05, "colour": (1.0, 1.0, 1.0)}
# A day's sun (topnav.sim.days) shadows the ground this far ahead of the camera, seen from a
# light this far from it: far enough for the shadow map to cover most of the view.
DAY_SHADOW_AHEAD_M = 2.0
DAY_SHADOW_DISTANCE_M = 6.0
# Shadowed renders (Env.set_light with a shadow target). TinyRenderer draws its shadow map
# from lightDirection * lightDistance towards the world origin, through the camera's own
# projection, and calls a fragment lit when its depth is within 0.05 - NEAR of the map's
# (clip units, about metres): at NEAR_M (0.05) that margin is nil and every surface not
# facing the light shadows itself in stripes. Shadowed renders therefore use this near plane
# (a 4 cm margin; nothing is drawn nearer than the agent's radius anyway), and the world is
# moved so that the shadow target sits at the origin.
SHADOW_NEAR_M = 0.01
# What a scanned room's scan lacks (holes, the ceiling it never saw) renders in this colour.
NEUTRAL_RGB = (150, 150, 150)


def wrap_angle(a: float) -> float:
    """``a`` wrapped to (-pi, pi]."""
    w = math.remainder(a, 2 * math.pi)
    return math.pi if w == -math.pi else w


def intrinsics(size: int = IMAGE_SIZE, hfov_deg: float = HFOV_DEG) -> np.ndarray:
    """Pinhole K of a square image; pixel centres at integer coordinates (cx = (size-1)/2)."""
    f = (size / 2) / math.tan(math.radians(hfov_deg) / 2)
    c = (size - 1) / 2
    return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


def camera_pose_world(pose: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """T_world_cam (4x4) for the robot pose (x, y, yaw): OpenCV axes (x right, y down,
    z forward), camera at (x, y, CAMERA_HEIGHT_M) looking along yaw."""
    x, y, yaw = (float(v) for v in np.asarray(pose, float).reshape(3))
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, 0] = (s, -c, 0.0)  # right
    T[:3, 1] = (0.0, 0.0, -1.0)  # down
    T[:3, 2] = (c, s, 0.0)  # forward
    T[:3, 3] = (x, y, CAMERA_HEIGHT_M)
    return T


def move(pose: tuple[float, float, float] | np.ndarray, action: str,
         distance_m: float = D_STEP_M) -> np.ndarray:
    """The pose after ``action`` if nothing is in the way (the unicycle's exact kinematics);
    ``distance_m``: a forward's length."""
    if action not in ALL_ACTIONS:
        raise ValueError(f"action {action!r}: expected one of {', '.join(ALL_ACTIONS)}")
    x, y, yaw = (float(v) for v in np.asarray(pose, float).reshape(3))
    if action == "forward":
        return np.array([x + distance_m * math.cos(yaw), y + distance_m * math.sin(yaw), yaw])
    if action == "left":
        return np.array([x, y, wrap_angle(yaw + THETA_STEP_RAD)])
    if action == "right":
        return np.array([x, y, wrap_angle(yaw - THETA_STEP_RAD)])
    return np.array([x, y, yaw])


def sweep(pose: tuple[float, float, float] | np.ndarray,
          distance_m: float = D_STEP_M) -> tuple[np.ndarray, np.ndarray]:
    """The SWEEP_POINTS places (x, y) a forward of ``distance_m`` from ``pose`` is checked
    at for collisions."""
    x, y, yaw = (float(v) for v in np.asarray(pose, float).reshape(3))
    d = np.linspace(distance_m / SWEEP_POINTS, distance_m, SWEEP_POINTS)
    return x + math.cos(yaw) * d, y + math.sin(yaw) * d


@dataclass
class Observation:
    """One RGB-D frame with the ground-truth pose it was taken at."""

    rgb: np.ndarray  # uint8 (H, W, 3)
    depth: np.ndarray  # float32 (H, W) metres, 0 = no surface
    pose: np.ndarray  # float64 (3,) x, y, yaw
    blocked: bool = False


# ---------------------------------------------------------------- meshes


def _cuts(length: float) -> list[float]:
    """Fractions 0 .. 1 cutting ``length`` into panels of at most PANEL_M (inner cuts shifted
    by CUT_SHIFT_M off round coordinates)."""
    n = max(1, math.ceil(length / PANEL_M - 1e-9))
    shift = CUT_SHIFT_M / length
    return [0.0, *(i / n + shift for i in range(1, n)), 1.0]


class _Mesh:
    """Triangles of one body, in world coordinates, with texture coordinates.

    Faces are given texture rectangles as fractions of the image (u = columns from the
    left, v = rows from the top); pybullet's v counts from the bottom row, so it is
    stored flipped (shifted by a whole number to stay positive where textures repeat).
    """

    def __init__(self) -> None:
        self.vertices: list[list[float]] = []
        self.uvs: list[list[float]] = []
        self.normals: list[list[float]] = []
        self.indices: list[int] = []

    def face(self, bl: np.ndarray, right: np.ndarray, up: np.ndarray,
             uv: tuple[float, float, float, float]) -> None:
        """Quad with bottom-left corner ``bl`` spanning ``right`` x ``up``, visible from the side
        of right x up (TinyRenderer culls back faces). uv = (u_left, v_top, u_right, v_bottom).

        Large quads are split into panels of at most PANEL_M: TinyRenderer scans the screen
        bounding box of every triangle, so long thin triangles in perspective cost far more
        than the pixels they cover.
        """
        n = np.cross(right, up)
        n = [float(c) for c in n / np.linalg.norm(n)]
        u0, v0, u1, v1 = uv
        flip = math.ceil(max(v0, v1) - 1e-9)
        ra, rb = _cuts(float(np.linalg.norm(right))), _cuts(float(np.linalg.norm(up)))
        nr, nu = len(ra) - 1, len(rb) - 1
        base = len(self.vertices)
        for b in rb:
            for a in ra:
                self.vertices.append([float(c) for c in bl + right * a + up * b + _RENDER_SHIFT])
                self.uvs.append([u0 + (u1 - u0) * a, flip - (v1 + (v0 - v1) * b)])
                self.normals.append(n)
        for j in range(nu):
            for i in range(nr):
                k = base + j * (nr + 1) + i
                self.indices += [k, k + 1, k + nr + 2, k, k + nr + 2, k + nr + 1]


    def to_obj(self) -> str:
        """Wavefront OBJ text of the mesh (the EGL renderer loads meshes from files)."""
        lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in self.vertices]
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in self.uvs]
        lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in self.normals]
        idx = self.indices
        for i in range(0, len(idx), 3):
            a, b, c = (k + 1 for k in idx[i:i + 3])
            lines.append(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}")
        return "\n".join(lines) + "\n"


def mesh_file(mesh: _Mesh) -> Path:
    """The mesh as an OBJ file in the cache, named by its content (atomic write)."""
    text = mesh.to_obj()
    folder = cache_dir().parent / "meshes"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{hashlib.sha1(text.encode()).hexdigest()[:20]}.obj"
    if not path.exists():
        atomic_write_bytes(path, text.encode())
    return path


_Z = np.array([0.0, 0.0, 1.0])
_DRAW_RANK = {"wall": 0, "box": 1, "floor": 2, "ceiling": 3}


def _side(mesh: _Mesh, bottom_centre: np.ndarray, normal: np.ndarray, width: float,
          height: float, uv: tuple[float, float, float, float]) -> None:
    """A vertical face of ``width`` x ``height`` facing ``normal``."""
    right = np.cross(-normal, _Z)
    mesh.face(bottom_centre - right * width / 2, right * width, _Z * height, uv)


def _wall_meshes(part: Part) -> list[tuple[_Mesh, float, float]]:
    """Both sides of a wall, each its own texture; the end caps (door jambs) go with side A."""
    cx, cy = part.center
    length, thick, h = part.size
    u = np.array([math.cos(part.yaw), math.sin(part.yaw), 0.0])
    n = np.array([-u[1], u[0], 0.0])
    c = np.array([cx, cy, 0.0])
    a, b = c - u * length / 2, c + u * length / 2
    t = thick / 2
    side_a, side_b = _Mesh(), _Mesh()
    _side(side_a, c + n * t, n, length, h, (0.0, 0.0, 1.0, 1.0))
    _side(side_b, c - n * t, -n, length, h, (0.0, 0.0, 1.0, 1.0))
    cap = (0.0, 0.0, thick / length, 1.0)
    _side(side_a, a, -u, thick, h, cap)
    _side(side_a, b, u, thick, h, cap)
    return [(side_a, length, h), (side_b, length, h)]


def _box_mesh(part: Part) -> tuple[_Mesh, float, float]:
    """A box with its faces unwrapped side by side on one texture (each face unique)."""
    cx, cy = part.center
    sx, sy, sz = part.size
    ex = np.array([math.cos(part.yaw), math.sin(part.yaw), 0.0])
    ey = np.array([-ex[1], ex[0], 0.0])
    c = np.array([cx, cy, part.z0])
    perim = 2 * (sx + sy)
    tw, th = perim + sx, max(sz, sy)
    mesh = _Mesh()
    s = 0.0
    for normal, width, depth in ((-ey, sx, sy), (ex, sy, sx), (ey, sx, sy), (-ex, sy, sx)):
        _side(mesh, c + normal * depth / 2, normal, width, sz,
              (s / tw, 0.0, (s + width) / tw, sz / th))
        s += width
    top = (perim / tw, 0.0, (perim + sx) / tw, sy / th)
    corner = c - ex * sx / 2 - ey * sy / 2
    mesh.face(corner + _Z * sz, ex * sx, ey * sy, top)
    if part.z0 > 0.0:  # raised parts (shelves, lamps) show their underside
        mesh.face(corner + ey * sy, ex * sx, -ey * sy, top)
    return mesh, tw, th


def _flat_meshes(part: Part) -> list[tuple[_Mesh, float, float]]:
    """A floor (facing up) or ceiling (facing down) rectangle; with ``tile_m``, square
    pieces of that size, each with a texture of its own (one texture repeated would make
    the floor repeat every ``tile_m``, and registration fits whole-piece shifts)."""
    cx, cy = part.center
    sx, sy, _ = part.size
    step = part.tile_m or max(sx, sy)
    tw, th = (step, step) if part.tile_m else (sx, sy)  # the texture's size in metres
    x0, y0 = cx - sx / 2, cy - sy / 2
    meshes = []
    for px in np.arange(0.0, sx - 1e-9, step):
        for py in np.arange(0.0, sy - 1e-9, step):
            w, h = min(step, sx - px), min(step, sy - py)
            uv = (0.0, 0.0, w / tw, h / th)
            mesh = _Mesh()
            if part.role == "floor":
                mesh.face(np.array([x0 + px, y0 + py, part.z0]), np.array([w, 0, 0.0]),
                          np.array([0, h, 0.0]), uv)
            else:
                mesh.face(np.array([x0 + px, y0 + py + h, part.z0]), np.array([w, 0, 0.0]),
                          np.array([0, -h, 0.0]), uv)
            meshes.append((mesh, tw, th))
    return meshes


def part_meshes(part: Part) -> list[tuple[_Mesh, float, float]]:
    """The meshes of a part with the physical size (width, height, metres) of each texture."""
    if part.role == "wall":
        return _wall_meshes(part)
    if part.role == "box":
        return [_box_mesh(part)]
    if part.role in ("floor", "ceiling"):
        return _flat_meshes(part)
    raise ValueError(f"part {part.name!r}: unknown role {part.role!r}")


# ---------------------------------------------------------------- collisions


# ---------------------------------------------------------------- the environment


class Env:
    """One scene in its own pybullet client. Use :func:`topnav.sim.make_env`."""

    def __init__(self, spec: SceneSpec, renderer: str = "tiny",
                 hfov_deg: float = HFOV_DEG, day: Day | None = None) -> None:
        if renderer not in ("tiny", "egl"):
            raise ValueError(f"renderer {renderer!r}: expected 'tiny' or 'egl'")
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"hfov_deg {hfov_deg!r}: expected an angle in (0, 180) degrees")
        self.spec = spec
        self.name, self.seed = spec.name, spec.seed
        self.day = day if day is not None else TEACH_DAY
        self.routes: dict[str, Route] = dict(spec.routes)
        self.intrinsics = intrinsics(hfov_deg=hfov_deg)
        self._client = p.connect(p.DIRECT)
        self._renderer = p.ER_TINY_RENDERER
        if renderer == "egl":
            self._load_egl()
        self._textures: dict[str, int] = {}
        # Bodies are drawn in creation order and TinyRenderer shades every fragment that
        # passes the depth test: occluders first (walls, then furniture) lets most hidden
        # floor and ceiling fragments fail the test before shading (house: -20 % time).
        if spec.mesh is not None:
            # A scan's textured OBJ: its material file and images are beside it.
            shape = p.createVisualShape(p.GEOM_MESH, fileName=str(spec.mesh),
                                        physicsClientId=self._client)
            p.createMultiBody(0, -1, shape, physicsClientId=self._client)
        for part in sorted(spec.parts, key=lambda q: _DRAW_RANK[q.role]):
            self._add_body(part)
        self._static = footprint_array([q for q in spec.parts if q.solid])
        self._occupancy = spec.occupancy
        # Obstacles and changes share one id space (remove_obstacle takes either); changes
        # are also numbered among themselves, which names (and seeds) their textures.
        self._obstacles: dict[int, tuple[Part, list[int]]] = {}
        self._obstacle_count = 0
        self._change_count = 0
        self._footprints = self._static
        self._light = {**DEFAULT_LIGHT, "shadow_target": None, "shadow_distance": 2.5}
        self._shadow_ahead = False
        if self.day.light is not None:
            light = self.day.light
            self._light.update(direction=light.direction, ambient=light.ambient,
                               diffuse=light.diffuse, specular=light.specular,
                               colour=light.colour, shadow_distance=DAY_SHADOW_DISTANCE_M)
            self._shadow_ahead = light.shadows
        # The day's sensor noise, drawn afresh for every render (reproducible per run).
        self._noise = rng_for(spec.seed, spec.name, "day-noise", self.day.number)
        # A square image: pybullet's (vertical) fov is the horizontal one.
        self._proj = p.computeProjectionMatrixFOV(hfov_deg, 1.0, NEAR_M, FAR_M,
                                                  physicsClientId=self._client)
        self._proj_shadow = p.computeProjectionMatrixFOV(hfov_deg, 1.0, SHADOW_NEAR_M, FAR_M,
                                                         physicsClientId=self._client)
        first = next(iter(self.routes.values()))
        self._pose = np.array(first.start, float)

    def _load_egl(self) -> None:
        spec = importlib.util.find_spec("eglRenderer")
        if spec is None or spec.origin is None:
            self.close()
            raise RuntimeError("renderer 'egl': pybullet's eglRenderer plugin is not installed")
        if p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=self._client) < 0:
            self.close()
            raise RuntimeError("renderer 'egl': the eglRenderer plugin failed to load (no EGL?)")
        self._renderer = p.ER_BULLET_HARDWARE_OPENGL

    def _texture(self, surface: str, kind: str, w: float, h: float, theme: str | None) -> int:
        path = str(texture_file(self.name, self.seed, surface, kind, w, h, theme))
        if path not in self._textures:
            self._textures[path] = p.loadTexture(path, physicsClientId=self._client)
        return self._textures[path]

    def _add_body(self, part: Part, surface: str | None = None) -> list[int]:
        bodies = []
        for k, (mesh, tw, th) in enumerate(part_meshes(part)):
            if self._renderer == p.ER_BULLET_HARDWARE_OPENGL:
                # The EGL plugin cannot take in-memory meshes (it crashes): give it OBJ files.
                shape = p.createVisualShape(p.GEOM_MESH, fileName=str(mesh_file(mesh)),
                                            physicsClientId=self._client)
            else:
                shape = p.createVisualShape(
                    p.GEOM_MESH, vertices=mesh.vertices, indices=mesh.indices, uvs=mesh.uvs,
                    normals=mesh.normals, physicsClientId=self._client)
            body = p.createMultiBody(0, -1, shape, physicsClientId=self._client)
            tex = self._texture(f"{surface or part.name}-{k}", part.kind, tw, th, part.theme)
            p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                                physicsClientId=self._client)
            bodies.append(body)
        return bodies

    # -- state

    @property
    def pose(self) -> np.ndarray:
        """Ground-truth (x, y, yaw), yaw wrapped to (-pi, pi]; for scoring and plots only."""
        return self._pose.copy()

    def _clearance(self, x: float | np.ndarray, y: float | np.ndarray) -> np.ndarray:
        """Distance from each point to the nearest footprint, or a scan's surface."""
        clear = disc_clearance(x, y, self._footprints)
        if self._occupancy is not None:
            clear = np.minimum(clear, self._occupancy.clearance(x, y))
        return clear

    def collides(self, x: float, y: float) -> bool:
        """Would the agent disc centred at (x, y) touch a wall, furniture or an obstacle?"""
        return bool(self._clearance(x, y)[0] < AGENT_RADIUS_M)

    def clearance(self, x: float, y: float) -> float:
        """Distance from (x, y) to the nearest solid footprint, or the nearest place a scan's
        floor plan does not hold free (metres, 0 inside one)."""
        return float(self._clearance(x, y)[0])

    def reset(self, pose: tuple[float, float, float] | np.ndarray | None = None) -> Observation:
        """Place the agent at ``pose`` (default: the first route's start) and observe."""
        if pose is None:
            pose = next(iter(self.routes.values())).start
        arr = np.asarray(pose, float).reshape(-1)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"reset pose {pose!r}: expected finite (x, y, yaw)")
        self._pose = np.array([arr[0], arr[1], wrap_angle(arr[2])])
        return self.observe()

    def forward_blocked(self, pose: tuple[float, float, float] | np.ndarray | None = None,
                        distance_m: float = D_STEP_M) -> bool:
        """Would a forward of ``distance_m`` from ``pose`` (default: the current one) collide on
        its way?"""
        xs, ys = sweep(self._pose if pose is None else pose, distance_m)
        return bool(np.any(self._clearance(xs, ys) < AGENT_RADIUS_M))

    def step(self, action: str, distance_m: float | None = None) -> Observation:
        """Execute one action and observe; a colliding ``forward`` leaves the pose unchanged.
        ``distance_m``: a forward shorter than the step (None: ``D_STEP_M``)."""
        length = D_STEP_M if distance_m is None else float(distance_m)
        if not 0.0 <= length <= D_STEP_M:
            raise ValueError(f"forward distance {distance_m!r} m: expected 0 to {D_STEP_M} m")
        new = move(self._pose, action, length)
        blocked = action == "forward" and self.forward_blocked(distance_m=length)
        if not blocked:
            self._pose = new
        obs = self.observe()
        obs.blocked = blocked
        return obs

    def observe(self) -> Observation:
        """Render RGB and metric depth at the current pose, without moving."""
        T = camera_pose_world(self._pose)
        light = self._light
        target = light["shadow_target"]
        if self._shadow_ahead:  # a day's sun: shadows over what the camera looks at
            target = T[:3, 3] + T[:3, 2] * DAY_SHADOW_AHEAD_M
        if target is None:
            return self._render(T[:3, 3], T[:3, 2], self._proj, NEAR_M)
        # The shadow map looks at the world origin: move the world so the target is there.
        offset = np.asarray(target, float)
        self._move_world(-offset)
        try:
            return self._render(T[:3, 3] - offset, T[:3, 2], self._proj_shadow, SHADOW_NEAR_M,
                                light_distance=light["shadow_distance"])
        finally:
            self._move_world(np.zeros(3))

    def _render(self, eye: np.ndarray, forward: np.ndarray, proj: Sequence[float], near: float,
                light_distance: float | None = None) -> Observation:
        """One getCameraImage; shadows cast from ``light_distance`` when given."""
        shadow = {} if light_distance is None else {"lightDistance": light_distance}
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), [0, 0, 1],
                                   physicsClientId=self._client)
        light = self._light
        _, _, rgba, buf, _ = p.getCameraImage(
            IMAGE_SIZE, IMAGE_SIZE, view, proj, lightDirection=list(light["direction"]),
            lightColor=list(light["colour"]), lightAmbientCoeff=light["ambient"],
            lightDiffuseCoeff=light["diffuse"], lightSpecularCoeff=light["specular"],
            renderer=self._renderer, flags=p.ER_NO_SEGMENTATION_MASK,
            shadow=int(light_distance is not None), physicsClientId=self._client, **shadow)
        rgb = np.asarray(rgba, np.uint8).reshape(IMAGE_SIZE, IMAGE_SIZE, 4)[..., :3].copy()
        buf = np.asarray(buf, np.float32).reshape(IMAGE_SIZE, IMAGE_SIZE)
        depth = (FAR_M * near / (FAR_M - (FAR_M - near) * buf.astype(np.float64)))
        missed = buf >= 1.0 - 1e-6
        depth[missed] = 0.0  # no surface hit
        if self.spec.mesh is not None:
            rgb[missed] = NEUTRAL_RGB  # what the scan never saw
        if self.day.camera is not None:
            rgb = respond(rgb, self.day.camera, self._noise)
        return Observation(rgb, depth.astype(np.float32), self.pose, False)

    def _move_world(self, position: np.ndarray) -> None:
        """Place every body's origin at ``position`` (bodies are built in world coordinates)."""
        for k in range(p.getNumBodies(physicsClientId=self._client)):
            body = p.getBodyUniqueId(k, physicsClientId=self._client)
            p.resetBasePositionAndOrientation(body, position.tolist(), [0, 0, 0, 1],
                                              physicsClientId=self._client)

    # -- scene edits

    def add_obstacle(self, size: tuple[float, float, float] = (0.4, 0.4, 0.8),
                     pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> int:
        """Add a box obstacle (sx, sy, sz metres) standing at (x, y, yaw); returns its id."""
        sx, sy, sz = (float(v) for v in size)
        x, y, yaw = (float(v) for v in pose)
        if min(sx, sy, sz) <= 0:
            raise ValueError(f"obstacle size {size!r}: expected three positive lengths")
        self._obstacle_count += 1
        oid = self._obstacle_count
        part = Part(f"obstacle{oid}", "box", "obstacle", (x, y), (sx, sy, sz), yaw)
        self._obstacles[oid] = (part, self._add_body(part, surface=f"obstacle{oid}"))
        self._refresh_footprints()
        return oid

    def add_change(self, size: float = CHANGE_SIZE_M,
                   pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> int:
        """Add a scene change standing at (x, y, yaw); returns its id (for remove_obstacle).

        A solid panel ``size`` m wide (along yaw), CHANGE_DEPTH_M deep and CHANGE_HEIGHT_M
        tall, in the "change" texture: big rings over bold stripes, unlike any wall, so a
        view that holds it embeds far from the mapped keyframes. Its texture depends on the
        scene, its seed and the change's number (1, 2, ... in the order added).
        """
        x, y, yaw = (float(v) for v in pose)
        if not (math.isfinite(size) and size > 0):
            raise ValueError(f"change size {size!r}: expected a positive length")
        self._obstacle_count += 1
        self._change_count += 1
        name = f"change{self._change_count}"
        part = Part(name, "box", "change", (x, y),
                    (float(size), CHANGE_DEPTH_M, CHANGE_HEIGHT_M), yaw)
        self._obstacles[self._obstacle_count] = (part, self._add_body(part, surface=name))
        self._refresh_footprints()
        return self._obstacle_count

    def remove_obstacle(self, obstacle_id: int) -> None:
        """Remove an obstacle or a change added by :meth:`add_obstacle` or :meth:`add_change`."""
        if obstacle_id not in self._obstacles:
            raise KeyError(f"obstacle {obstacle_id!r}: no such obstacle "
                           f"(present: {sorted(self._obstacles)})")
        _, bodies = self._obstacles.pop(obstacle_id)
        for body in bodies:
            p.removeBody(body, physicsClientId=self._client)
        self._refresh_footprints()

    def _refresh_footprints(self) -> None:
        extra = footprint_array([part for part, _ in self._obstacles.values()])
        self._footprints = np.concatenate([self._static, extra]) if len(extra) else self._static

    def set_light(self, direction: tuple[float, float, float] = DEFAULT_LIGHT["direction"],
                  ambient: float = 0.6, diffuse: float = 0.35, specular: float = 0.05, *,
                  shadow_target: Sequence[float] | None = None,
                  shadow_distance: float = 2.5) -> None:
        """Light direction (world frame, towards the light) and shading coefficients.

        Shading is directional (TinyRenderer has no point lights). With ``shadow_target`` (a
        world point) renders also cast shadows, as seen from a light ``shadow_distance``
        metres from the target along ``direction`` with the camera's field of view: place the
        target in view and the light near the camera to shadow what the camera sees, as a
        flash would. TinyRenderer dims shadowed direct light to 0.8 (its fixed factor), not to
        nothing. The defaults are the navigation light, without shadows.
        """
        d = np.asarray(direction, float).reshape(-1)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
            raise ValueError(f"light direction {direction!r}: expected a non-zero 3-vector")
        for label, v in (("ambient", ambient), ("diffuse", diffuse), ("specular", specular)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"light {label} {v!r}: expected a finite value >= 0")
        target = None
        if shadow_target is not None:
            t = np.asarray(shadow_target, float).reshape(-1)
            if t.shape != (3,) or not np.all(np.isfinite(t)):
                raise ValueError(f"shadow target {shadow_target!r}: expected a finite 3-vector")
            if not (math.isfinite(shadow_distance) and shadow_distance > 0):
                raise ValueError(f"shadow distance {shadow_distance!r}: expected a length > 0")
            # The shadow map's view has up = +z: a light straight above or below has none.
            if np.linalg.norm(d[:2]) < 1e-3 * np.linalg.norm(d):
                raise ValueError(f"light direction {direction!r}: a shadowing light may not "
                                 "be vertical")
            target = tuple(t.tolist())
        self._light = {"direction": tuple(d.tolist()), "ambient": float(ambient),
                       "diffuse": float(diffuse), "specular": float(specular),
                       "colour": self._light["colour"],
                       "shadow_target": target, "shadow_distance": float(shadow_distance)}

    def obstacle_footprints(self) -> list[Part]:
        """The obstacles and changes present now, as parts (for plots; changes have kind
        "change")."""
        return [part for part, _ in self._obstacles.values()]

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self._client is not None and self._client >= 0:
            p.disconnect(physicsClientId=self._client)
        self._client = None

    def __enter__(self) -> Env:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter shutdown pybullet may already be gone.
        with contextlib.suppress(Exception):
            self.close()


def change_yaw(spec: SceneSpec, x: float, y: float) -> float:
    """The yaw apply_scene_edits gives a change at (x, y): that of the nearest wall (in a
    scan, along the nearest edge of its free space)."""
    walls = [q for q in spec.parts if q.role == "wall"]
    if not walls:
        return spec.occupancy.wall_yaw(x, y) if spec.occupancy is not None else 0.0
    dist = [disc_clearance(x, y, footprint_array([q]))[0] for q in walls]
    return walls[int(np.argmin(dist))].yaw


def _edit_items(label: str, items: Sequence[Sequence[float]],
                default_size: float) -> list[tuple[float, float, float]]:
    """``[x, y]`` / ``[x, y, size]`` items as (x, y, size); a bad item -> ValueError."""
    out = []
    for k, item in enumerate(items):
        values = list(item) if isinstance(item, (list, tuple, np.ndarray)) else None
        ok = (values is not None and len(values) in (2, 3)
              and all(isinstance(v, (int, float, np.integer, np.floating))
                      and not isinstance(v, bool) and math.isfinite(v) for v in values))
        if ok and len(values) == 2:
            values.append(default_size)
        if not ok or values[2] <= 0:
            raise ValueError(f"{label} {k + 1} {item!r}: expected [x, y] or [x, y, size]: two "
                             f"or three finite numbers in metres, size > 0")
        out.append((float(values[0]), float(values[1]), float(values[2])))
    return out


def apply_scene_edits(env: Env, obstacles: Sequence[Sequence[float]],
                      changes: Sequence[Sequence[float]]) -> None:
    """Place a navigation run's obstacles and changes (each ``[x, y]`` or ``[x, y, size]``).

    An obstacle is a size x size x OBSTACLE_HEIGHT_M box (default size OBSTACLE_SIZE_M),
    yaw 0. A change (default size CHANGE_SIZE_M) stands parallel to its nearest wall, as
    furniture would: beside a path along a corridor or a wall it then stays beside it
    rather than reaching across. Every item is checked before any is placed.
    """
    boxes = _edit_items("obstacle", obstacles, OBSTACLE_SIZE_M)
    panels = _edit_items("change", changes, CHANGE_SIZE_M)
    for x, y, size in boxes:
        env.add_obstacle(size=(size, size, OBSTACLE_HEIGHT_M), pose=(x, y, 0.0))
    for x, y, size in panels:
        env.add_change(size=size, pose=(x, y, change_yaw(env.spec, x, y)))
