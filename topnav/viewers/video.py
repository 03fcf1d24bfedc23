"""A recorded run as a video (``topnav video``): one frame per step (per recorded command).

Each frame shows the camera view beside the active keyframe's image with the inlier matches
of a registration recomputed by the run's own backend, mode and seed; a top-down panel
(floor plan, map, driven path, the robot); and a caption: the step, the action, the
similarity to the active keyframe and the planner's events. The recording's dataflow
metadata names the scene and the map or memory folder. What cannot be found (a moved map,
no floor plan) is left out of the frames and listed in the result.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from topnav.files import atomic_output, atomic_write_bytes
from topnav.navigation.events import event_text
from topnav.perception.registration import spread_matches
from topnav.progress import QUIET, Progress
from topnav.transport import bus
from topnav.transport.recording import (
    iter_messages,
    recorded_dataflow,
    recorded_folder,
    recorded_frames,
    summarize,
)

VIEW_PX = 384  # the camera and keyframe views, scaled up from 256 px
CAPTION_PX = 52
MAX_MATCH_LINES = 80  # more lines hide the images
GIF_WIDTH_PX = 480
GIF_MAX_FRAMES = 150
FONT = cv2.FONT_HERSHEY_SIMPLEX

# BGR colours
WHITE, GREY, GREEN, RED, BLUE, ORANGE = ((255, 255, 255), (90, 90, 90), (60, 200, 60),
                                         (60, 60, 230), (180, 119, 31), (14, 127, 255))


class VideoError(ValueError):
    """A recording that gives no video, or an output that cannot be written."""


@dataclass
class Step:
    """What a recording holds about one step (the frame ``seq`` and its command)."""

    seq: int
    action: str
    keyframe: int | None = None
    candidates: int = 0
    registration: dict[str, Any] | None = None
    embedding: np.ndarray | None = None
    events: list[dict[str, Any]] = field(default_factory=list)


def recorded_steps(path: str | os.PathLike[str]) -> dict[int, Step]:
    """seq -> :class:`Step`, one per recorded command; the first message of each key per
    seq counts (a stale step sends its request again)."""
    keys = (bus.COMMAND_KEY, bus.KEYFRAME_KEY, bus.REGISTRATION_KEY, bus.EMBEDDING_KEY,
            bus.EVENT_KEY)
    by_key: dict[str, dict[int, Any]] = {k: {} for k in keys}
    events: dict[int, list[dict[str, Any]]] = {}
    for topic, payload, _t in iter_messages(path, topics=[f"*/{k}" for k in keys]):
        key = next(k for k in keys if topic.endswith("/" + k))
        msg = bus.decode(payload)
        if key == bus.EVENT_KEY:
            events.setdefault(msg["seq"], []).append(msg)
        else:
            by_key[key].setdefault(msg["seq"], msg)
    steps = {}
    for seq, command in sorted(by_key[bus.COMMAND_KEY].items()):
        step = Step(seq, command["action"], events=events.get(seq, []))
        request = by_key[bus.KEYFRAME_KEY].get(seq)
        if request is not None and request.get("candidates"):
            step.candidates = len(request["candidates"])
        elif request is not None:
            step.keyframe = int(request["keyframe"])
        step.registration = by_key[bus.REGISTRATION_KEY].get(seq)
        embedding = by_key[bus.EMBEDDING_KEY].get(seq)
        step.embedding = None if embedding is None else embedding["vector"]
        steps[seq] = step
    return steps


class TopDown:
    """The floor plan with the map, drawn once by matplotlib; per step the driven path and
    the robot are drawn over a copy (OpenCV), so a long run stays quick."""

    def __init__(self, spec: Any, graph: Any = None, keyframe_poses: Any = None,
                 obstacles: Any = (), changes: Any = (), goal: Any = None,
                 height_px: int = VIEW_PX) -> None:
        import matplotlib.pyplot as plt

        from topnav.viewers.plots import (
            draw_floor_plan,
            draw_keyframes,
            draw_scene_edits,
            draw_topological_map,
        )

        x0, y0, x1, y1 = spec.bounds
        width_px = int(np.clip(height_px * (x1 - x0 + 1) / (y1 - y0 + 1), 256, 768)) // 2 * 2
        dpi = 100
        fig, ax = plt.subplots(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
        fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.99)
        draw_floor_plan(ax, spec)
        draw_scene_edits(ax, obstacles, changes, spec)
        if graph is not None:
            draw_topological_map(ax, graph, node_size=5.0, alpha=0.5)
        elif keyframe_poses is not None:
            draw_keyframes(ax, np.asarray(keyframe_poses), ms=2.5)
        if goal is not None:
            ax.plot(goal[0], goal[1], "*", color="tab:red", mec="darkred", ms=14, zorder=10)
        ax.set_axis_off()
        fig.canvas.draw()
        self.image = cv2.cvtColor(np.asarray(fig.canvas.buffer_rgba()), cv2.COLOR_RGBA2BGR)
        self._transform = ax.transData
        self._height = self.image.shape[0]
        self._px_per_m = float(np.linalg.norm(self.pixels([[1.0, 0.0]]) - self.pixels([[0, 0]])))
        plt.close(fig)

    def pixels(self, xy: Any) -> np.ndarray:
        """World (x, y) rows -> image pixels (column, row)."""
        disp = self._transform.transform(np.asarray(xy, float).reshape(-1, 2))
        return np.column_stack([disp[:, 0], self._height - disp[:, 1]])

    def draw(self, path_xy: np.ndarray, pose: Any, target: Any = None) -> np.ndarray:
        """The static panel with the path so far, the robot at ``pose`` (x, y, yaw) and a
        ring on ``target`` (the active keyframe's pose)."""
        img = self.image.copy()
        if len(path_xy) > 1:
            cv2.polylines(img, [np.round(self.pixels(path_xy)).astype(np.int32)], False, BLUE,
                          2, cv2.LINE_AA)
        if target is not None:
            centre = tuple(int(v) for v in np.round(self.pixels(target[:2])[0]))
            cv2.circle(img, centre, 7, RED, 2, cv2.LINE_AA)
        if pose is not None:
            x, y, yaw = (float(v) for v in pose)
            radius = 0.2 * self._px_per_m  # the robot's disc
            centre_px = self.pixels([x, y])[0]
            nose = self.pixels([x + 0.35 * np.cos(yaw), y + 0.35 * np.sin(yaw)])[0]
            cv2.circle(img, tuple(int(v) for v in np.round(centre_px)), max(3, round(radius)),
                       BLUE, -1, cv2.LINE_AA)
            cv2.line(img, tuple(int(v) for v in np.round(centre_px)),
                     tuple(int(v) for v in np.round(nose)), WHITE, 2, cv2.LINE_AA)
        return img


def _blank(width: int, height: int, text: str) -> np.ndarray:
    img = np.full((height, width, 3), 40, np.uint8)
    y = height // 2
    for line in text.split("\n"):
        cv2.putText(img, line, (12, y), FONT, 0.5, WHITE, 1, cv2.LINE_AA)
        y += 22
    return img


def _fit_text(text: str, width: int, scale: float) -> str:
    while text and cv2.getTextSize(text, FONT, scale, 1)[0][0] > width:
        text = text[:-4] + "..."
    return text


def views_with_matches(obs_rgb: np.ndarray, key_rgb: np.ndarray | None, uv_obs: np.ndarray,
                       uv_key: np.ndarray, missing: str) -> np.ndarray:
    """The camera view beside the keyframe (or a panel saying ``missing``), the inlier
    matches as lines between them (BGR, 2 * VIEW_PX wide)."""
    scale = VIEW_PX / obs_rgb.shape[1]
    obs = cv2.resize(cv2.cvtColor(obs_rgb, cv2.COLOR_RGB2BGR), (VIEW_PX, VIEW_PX),
                     interpolation=cv2.INTER_NEAREST)
    key = (_blank(VIEW_PX, VIEW_PX, missing) if key_rgb is None else
           cv2.resize(cv2.cvtColor(key_rgb, cv2.COLOR_RGB2BGR), (VIEW_PX, VIEW_PX),
                      interpolation=cv2.INTER_NEAREST))
    img = np.hstack([obs, key])
    for ua, va, ub, vb in spread_matches(uv_obs, uv_key, MAX_MATCH_LINES) * scale:
        a, b = (int(ua), int(va)), (int(ub) + VIEW_PX, int(vb))
        cv2.line(img, a, b, GREEN, 1, cv2.LINE_AA)
        cv2.circle(img, a, 2, GREEN, -1)
        cv2.circle(img, b, 2, GREEN, -1)
    cv2.putText(img, "camera", (8, 20), FONT, 0.5, WHITE, 1, cv2.LINE_AA)
    if key_rgb is not None:
        cv2.putText(img, "active keyframe", (VIEW_PX + 8, 20), FONT, 0.5, WHITE, 1, cv2.LINE_AA)
    return img


def caption(step: Step, similarity: float | None, recoveries: int, width: int) -> np.ndarray:
    """Two lines: the step, action, keyframe, similarity, inliers; then its events."""
    parts = [f"step {step.seq}", step.action]
    if step.keyframe is not None:
        parts.append(f"keyframe {step.keyframe}")
    if step.candidates:
        parts.append(f"localizing over {step.candidates} keyframes")
    if similarity is not None:
        parts.append(f"similarity {similarity:.2f}")
    reg = step.registration
    if reg is not None:
        parts.append(f"{reg['inliers']} inliers" if reg["ok"] else "registration failed")
    parts.append(f"recoveries {recoveries}")
    events = [event_text(e) for e in step.events if e["event"] != "keyframe"]
    img = np.full((CAPTION_PX, width, 3), 20, np.uint8)
    cv2.putText(img, _fit_text("   ".join(parts), width - 16, 0.55), (8, 20), FONT, 0.55,
                WHITE, 1, cv2.LINE_AA)
    if events:
        alarm = any(e["event"] in ("recovery", "stopped", "relocalize", "edge_removed")
                    for e in step.events)
        cv2.putText(img, _fit_text("; ".join(events), width - 16, 0.5), (8, 42), FONT, 0.5,
                    (80, 80, 255) if alarm else (200, 200, 200), 1, cv2.LINE_AA)
    return img


class _Matcher:
    """The run's registration (backend, mode, seed), recomputed to draw its inliers."""

    def __init__(self, params: dict[str, Any], keyframes: Any, used: str | None = None) -> None:
        """``used``: the backend the run's registrations name (``auto`` as it resolved on
        the run's machine); else the run's parameter, resolved here."""
        from topnav.perception.backends import resolve_backend
        from topnav.perception.registration import Registrar
        from topnav.transport.dataflow.loading import operator_params

        p = operator_params("registration", params)
        self.backend = used or resolve_backend(p["backend"])
        self.registrar = Registrar(self.backend, mode=p["mode"], seed=p["seed"])
        self.keyframes = keyframes
        self._cached = keyframes.keyframe_features(self.backend) or [None] * len(keyframes)

    def inliers(self, frame: dict[str, Any], keyframe: int) -> tuple[np.ndarray, np.ndarray]:
        if self._cached[keyframe] is None:
            self._cached[keyframe] = self.registrar.features(self.keyframes.rgb[keyframe])
        _pose, uv_obs, uv_key = self.registrar.register_with_inliers(
            self.registrar.features(frame["rgb"]), frame["depth"], self._cached[keyframe],
            self.keyframes.depth[keyframe], frame["K"], key_K=self.keyframes.K_cam)
        return uv_obs, uv_key


def _scene_panel(camera: dict[str, Any], planner: dict[str, Any], graph: Any, keyframes: Any,
                 left_out: list[str]) -> TopDown | None:
    """The top-down panel of the recorded scene, its edits, the map and the goal (a map's
    goal node, a memory's last keyframe)."""
    from topnav.sim import SCENES, build_scene

    scene = camera.get("scene")
    if scene is None:
        return None  # no metadata: said once by the caller
    if scene not in SCENES:
        left_out.append(f"the top-down panel: the recording names no known scene ({scene})")
        return None
    poses = keyframes.poses_gt if keyframes is not None else None
    goal = None
    if poses is not None:
        node = planner.get("goal") if graph is not None else len(poses) - 1
        goal = poses[node] if isinstance(node, int) and 0 <= node < len(poses) else None
    return TopDown(build_scene(scene, int(camera.get("seed", 0))), graph=graph,
                   keyframe_poses=poses, obstacles=camera.get("obstacles") or (),
                   changes=camera.get("changes") or (), goal=goal)


def _keyframes(described: dict[str, Any], recording: Path,
               left_out: list[str]) -> tuple[Any, Any]:
    from topnav.mapping.memory import MemoryFileError
    from topnav.mapping.topomap import MapFileError, load_keyframes

    if "camera" not in described["operators"]:
        return None, None  # no metadata: said once by the caller
    params = described["operators"].get("map", {}).get("params", {})
    if not params.get("path"):
        left_out.append("keyframe images: the run served no map or memory (a teach run)")
        return None, None
    found = recorded_folder(recording, described, params["path"])
    if found is None:
        left_out.append(f"keyframe images, similarities, matches and the map: "
                        f"{params['path']} is not found (moved?)")
        return None, None
    try:
        return load_keyframes(found, bool(params.get("route")))
    except (MemoryFileError, MapFileError) as exc:
        left_out.append(f"keyframe images, similarities, matches and the map: {exc}")
        return None, None


def _gif(frames: list[np.ndarray], path: Path, fps: float, every: int) -> None:
    from PIL import Image

    images = [Image.fromarray(cv2.cvtColor(f, cv2.COLOR_BGR2RGB)).quantize(colors=128)
              for f in frames]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], loop=0,
                   duration=round(1000 * every / fps))
    atomic_write_bytes(path, buf.getvalue())


def write_video(recording: str | os.PathLike[str], out: str | os.PathLike[str],
                fps: float = 10.0, gif: bool = False,
                progress: Progress = QUIET) -> dict[str, Any]:
    """Write ``out`` (MP4, mp4v) from ``recording``, one frame per step; with ``gif`` also a
    small GIF beside it. Returns the files, the frame count and what was left out."""
    recording, out = Path(recording), Path(out)
    if out.suffix.lower() != ".mp4":
        raise VideoError(f"{out}: expected an .mp4 file to write")
    if not fps > 0:
        raise VideoError(f"--fps {fps}: expected a rate above 0")
    described = recorded_dataflow(recording)
    steps = recorded_steps(recording)
    # A drive recorded without commands (a real camera's, imported) shows each of its frames.
    every_frame = not steps
    shown = len(steps) or sum(c["message_count"] for c in summarize(recording)["channels"]
                              if c["topic"].endswith("/" + bus.FRAME_KEY))
    if not shown:
        raise VideoError(f"{recording}: no recorded commands or camera frames, so nothing to "
                         "show")
    left_out: list[str] = []
    if described is None:
        left_out.append("the keyframes and the top-down panel: the recording has no dataflow "
                        "metadata to name its map and scene (imported, or recorded by an older "
                        "recorder)")
        described = {"operators": {}}
    keyframes, graph = _keyframes(described, recording, left_out)
    ops = described["operators"]
    matcher = None
    if keyframes is not None and "registration" in ops:
        try:
            used = next((s.registration["backend"] for s in steps.values()
                         if s.registration and s.registration.get("backend")), None)
            matcher = _Matcher(ops["registration"].get("params", {}), keyframes, used)
        except (ValueError, OSError, RuntimeError) as exc:
            left_out.append(f"inlier matches: the run's registration backend does not load "
                            f"here ({exc})")
    panel = _scene_panel(ops.get("camera", {}).get("params", {}),
                         ops.get("planner", {}).get("params", {}), graph, keyframes, left_out)
    every = max(1, -(-shown // GIF_MAX_FRAMES))
    gif_frames: list[np.ndarray] = []
    writer = None
    written, recoveries, path_xy = 0, 0, []
    with atomic_output(out) as tmp, progress.bar(f"video {recording.name}", total=shown,
                                                 unit="step") as bar:
        try:
            for frame in recorded_frames(recording):
                step = Step(frame["seq"], "frame") if every_frame else steps.get(frame["seq"])
                pose = frame.get("pose_gt")
                if pose is not None:
                    path_xy.append(pose[:2])
                if step is None:
                    continue
                recoveries += sum(e["event"] == "recovery" for e in step.events)
                image = _frame(step, frame, keyframes, matcher, panel, np.array(path_xy),
                               recoveries)
                if writer is None:
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                             (image.shape[1], image.shape[0]))
                    if not writer.isOpened():
                        raise VideoError(f"{out}: OpenCV cannot write an mp4v video here")
                writer.write(image)
                if gif and written % every == 0:
                    scale = GIF_WIDTH_PX / image.shape[1]
                    gif_frames.append(cv2.resize(image, None, fx=scale, fy=scale,
                                                 interpolation=cv2.INTER_AREA))
                written += 1
                bar.update()
            if writer is None:
                raise VideoError(f"{recording}: no camera frames of the recorded steps")
        finally:
            if writer is not None:
                writer.release()  # before the file is renamed
    result: dict[str, Any] = {"video": str(out), "frames": written, "fps": fps,
                              "left_out": left_out}
    if gif:
        result["gif"] = str(out.with_suffix(".gif"))
        _gif(gif_frames, out.with_suffix(".gif"), fps, every)
    return result


def _frame(step: Step, frame: dict[str, Any], keyframes: Any, matcher: _Matcher | None,
           panel: TopDown | None, path_xy: np.ndarray, recoveries: int) -> np.ndarray:
    key_rgb, target, similarity = None, None, None
    uv_obs = uv_key = np.zeros((0, 2))
    known = keyframes is not None and step.keyframe is not None and (
        0 <= step.keyframe < len(keyframes))
    if known:
        key_rgb = keyframes.rgb[step.keyframe]
        if keyframes.poses_gt is not None:
            target = keyframes.poses_gt[step.keyframe]
        if step.embedding is not None:
            from topnav.perception.embedding import cosine_similarity

            similarity = float(cosine_similarity(step.embedding,
                                                 keyframes.embeddings[step.keyframe]))
        if matcher is not None:
            uv_obs, uv_key = matcher.inliers(frame, step.keyframe)
    missing = ("localizing" if step.candidates else
               "no keyframe\n(teaching)" if step.keyframe is None else
               f"keyframe {step.keyframe}\nnot found")
    views = views_with_matches(frame["rgb"], key_rgb, uv_obs, uv_key, missing)
    top = (panel.draw(path_xy, frame.get("pose_gt"), target) if panel is not None
           else _blank(VIEW_PX, VIEW_PX, "no floor plan"))
    row = np.hstack([views, top])
    return np.vstack([row, caption(step, similarity, recoveries, row.shape[1])])
