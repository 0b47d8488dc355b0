"""Camera poses in a scene: :func:`look_at` and :func:`sample_view` (a random hand-held view
of furniture from free space)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from smapkit.world.scene import Scene


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 ``world_T_cam`` (OpenCV camera: x right, y down, z forward) at ``eye`` looking at
    ``target``, with the image's up direction as close to ``up`` as possible."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight along up: pick any right vector
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def sample_view(scene: Scene, rng: np.random.Generator, margin: float = 0.3,
                height=(0.8, 1.8), min_distance: float = 1.0, pitch_deg=(-50.0, 20.0),
                roll_std: float = 0.05, min_object_share: float = 0.35, tries: int = 20) -> np.ndarray:
    """A random ``world_T_cam`` as a person or drone would hold a camera: a free-space eye
    (``height`` range in metres) looking at a random object (sometimes a random room point)
    at least ``min_distance`` away, pitch limited to ``pitch_deg``, small roll.

    Views where furniture and wall items cover less than ``min_object_share`` of a coarse
    65-degree view (the rest being bare floor, walls, ceiling) are redrawn up to ``tries``
    times; the best one is returned."""
    best, best_share = None, -1.0
    for _ in range(tries):
        T = _draw_view(scene, rng, margin, height, min_distance, pitch_deg, roll_std)
        share = _object_share(scene, T)
        if share > best_share:
            best, best_share = T, share
        if share >= min_object_share:
            break
    return best


def _draw_view(scene, rng, margin, height, min_distance, pitch_deg, roll_std):
    eye = 0.5 * (scene.room_min + scene.room_max)
    for _ in range(200):
        cand = rng.uniform(scene.room_min, scene.room_max)
        cand[2] = rng.uniform(*height)
        if scene.free_space(cand[None], margin)[0]:
            eye = cand
            break
    bounds = scene.objects_bounds()
    target = eye + np.array([1.0, 0.0, 0.0])
    for _ in range(50):
        if bounds and rng.random() < 0.95:
            lo, hi = bounds[int(rng.integers(len(bounds)))]
            cand = rng.uniform(lo, hi)
        else:
            cand = rng.uniform(scene.room_min, scene.room_max)
        if np.linalg.norm(cand - eye) > min_distance:
            target = cand
            break
    d = target - eye
    horiz = max(np.hypot(d[0], d[1]), 1e-6)
    pitch = np.clip(np.degrees(np.arctan2(d[2], horiz)), *pitch_deg)
    target = eye + np.array([d[0] / horiz, d[1] / horiz, np.tan(np.radians(pitch))])
    T = look_at(eye, target)
    roll = rng.normal(0, roll_std)
    c, s = np.cos(roll), np.sin(roll)
    T[:3, :3] = T[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return T


def _object_share(scene: Scene, world_T_cam: np.ndarray, w: int = 32, h: int = 24) -> float:
    """Share of a coarse 65-degree view's rays that hit something other than the room's shell."""
    T = np.asarray(world_T_cam, np.float64)
    return float(scene.object_share(T[:3, 3], T[:3, 3] + T[:3, 2], w=w, h=h)[0])
