"""Training mode: many synthetic scenes of posed RGB-D frames in ScanNet's export layout.

Each scene folder (what ScanNet's SensReader exports, so a ScanNet loader reads it)::

    <out>/scene_XXXX/color/<n>.jpg        RGB (or .png)
    <out>/scene_XXXX/depth/<n>.png        uint16 millimetres, 0 = invalid
    <out>/scene_XXXX/pose/<n>.txt         4x4 camera-to-world
    <out>/scene_XXXX/intrinsic/intrinsic_color.txt, intrinsic_depth.txt   4x4
    <out>/scene_XXXX/intrinsic/extrinsic_color.txt, extrinsic_depth.txt   4x4 identity
    <out>/scene_XXXX/smapkit_world.json   settings and summary (written last)

Colour and depth share one camera (same size and intrinsics). Scenes are written to a
temporary folder and renamed, so a finished scene is complete; a rerun skips finished
scenes. Scenes are spread over worker processes.

CLI: ``python -m smapkit.world.training --out DIR --scenes N --frames-per-scene M
--seed S --workers W [--width 256 --height 192 --fps 10]``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from smapkit.core.progress import Progress, ProgressOptions
from smapkit.core.types import PinholeCamera
from smapkit.io.atomic import atomic_path, remove_stale_temps
from smapkit.world.scene import SceneConfig

log = logging.getLogger(__name__)

MARKER = "smapkit_world.json"


@dataclass(frozen=True)
class TrainingConfig:
    """A training set.

    Attributes:
        scenes: number of scenes; scene ``i`` is ``scene_{i:04d}``.
        frames_per_scene: frames along one trajectory per scene.
        seed: master seed; scene ``i`` derives its own seeds from ``(seed, i)``.
        width / height: image size (fx = fy = 0.61 width, EuRoC-like field of view).
        fps: frame rate along the trajectory (sets the baseline between frames).
        difficulties: trajectory levels drawn per scene.
        image_format: ``jpg`` or ``png`` for colour.
        scene: room generator settings.
    """

    scenes: int = 10
    frames_per_scene: int = 200
    seed: int = 0
    width: int = 256
    height: int = 192
    fps: float = 10.0
    difficulties: tuple = ("easy", "medium")
    image_format: str = "jpg"
    jpeg_quality: int = 95
    scene: SceneConfig = SceneConfig()


def training_camera(config: TrainingConfig) -> PinholeCamera:
    w, h = config.width, config.height
    f = 0.6099 * w
    return PinholeCamera(w, h, f, f, (w - 1) / 2.0, (h - 1) / 2.0)


def scene_seeds(config: TrainingConfig, index: int) -> tuple[int, int, int, str]:
    """(scene seed, trajectory seed, render seed, difficulty) of scene ``index``."""
    ss = np.random.SeedSequence([config.seed, index])
    a, b, c, d = (int(x) for x in ss.generate_state(4) % (2**31 - 1))
    return a, b, c, config.difficulties[d % len(config.difficulties)]


def write_training_set(out: Path, config: TrainingConfig = TrainingConfig(), workers: int = 1,
                       progress: ProgressOptions = ProgressOptions()) -> list[Path]:
    """Write (or complete) the training set under ``out``; returns the scene folders.
    ``progress``: the scenes written, as the mapping run reports its frames."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [i for i in range(config.scenes) if not (out / f"scene_{i:04d}" / MARKER).is_file()]
    for i in todo:
        remove_stale_temps(out, f"scene_{i:04d}")
    log.info("training set %s: %d scenes to write, %d done", out, len(todo), config.scenes - len(todo))
    t0 = time.perf_counter()
    jobs = [(out, config, i) for i in todo]
    with Progress(len(todo), "training set", "scene", progress.interval_s, enabled=progress.enabled) as shown:
        if workers > 1 and len(todo) > 1:
            with mp.get_context("spawn").Pool(min(workers, len(todo)), initializer=_init_worker) as pool:
                for _ in pool.imap_unordered(_scene_job, jobs):
                    _scene_done(shown, t0, config)
        else:
            for job in jobs:
                _scene_job(job)
                _scene_done(shown, t0, config)
    return [out / f"scene_{i:04d}" for i in range(config.scenes)]


def _scene_done(shown: Progress, t0: float, config: TrainingConfig) -> None:
    """Count one more scene, with the frames rendered per second so far."""
    fps = (shown.count + 1) * config.frames_per_scene / max(time.perf_counter() - t0, 1e-9)
    shown.update(1, **{"frames/s": round(fps, 1)})


def _init_worker() -> None:
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)       # the torch ray caster's CPU work (smapkit.world.raycast)
    try:                           # one compile process per render process, not one per core each
        import torch._inductor.config as inductor

        inductor.compile_threads = 1
    except ImportError:
        pass


def _scene_job(job) -> Path:
    out, config, index = job
    return write_scene(out / f"scene_{index:04d}", config, index)


def write_scene(root: Path, config: TrainingConfig, index: int) -> Path:
    """Render scene ``index`` of ``config`` into ``root`` (atomically); returns ``root``."""
    from smapkit.world.render import Renderer
    from smapkit.world.scene import generate_scene
    from smapkit.world.sequence import depth_to_mm
    from smapkit.world.trajectory import TrajectoryConfig, make_trajectory

    if config.image_format not in ("jpg", "png"):
        raise ValueError(f"image_format must be jpg or png, got {config.image_format!r}")
    root = Path(root)
    if (root / MARKER).is_file():
        return root
    t0 = time.perf_counter()
    scene_seed, traj_seed, render_seed, difficulty = scene_seeds(config, index)
    with atomic_path(root) as tmp:          # a stale, incomplete scene at root is replaced
        for sub in ("color", "depth", "pose", "intrinsic"):
            (tmp / sub).mkdir(parents=True)
        scene = generate_scene(seed=scene_seed, config=config.scene)
        duration = config.frames_per_scene / config.fps
        traj = make_trajectory(scene, TrajectoryConfig(difficulty=difficulty, duration_s=duration), seed=traj_seed)
        renderer = Renderer(scene)
        rng = np.random.default_rng(render_seed)
        camera = training_camera(config)
        K44 = np.eye(4)
        K44[:3, :3] = camera.K
        for name in ("intrinsic_color", "intrinsic_depth"):
            np.savetxt(tmp / "intrinsic" / f"{name}.txt", K44, fmt="%.6f")
        for name in ("extrinsic_color", "extrinsic_depth"):
            np.savetxt(tmp / "intrinsic" / f"{name}.txt", np.eye(4), fmt="%.6f")
        params = [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality] if config.image_format == "jpg" else []
        times = np.arange(config.frames_per_scene) / config.fps
        poses = traj.camera_pose(times)
        for n, world_T_cam in enumerate(poses):
            rgb, depth = renderer.render(camera, world_T_cam, rng=rng)
            if not cv2.imwrite(str(tmp / "color" / f"{n}.{config.image_format}"),
                               cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params):
                raise OSError(f"could not write {tmp / 'color'}")
            cv2.imwrite(str(tmp / "depth" / f"{n}.png"), depth_to_mm(depth))
            np.savetxt(tmp / "pose" / f"{n}.txt", world_T_cam, fmt="%.8f")
        summary = {"config": dataclasses.asdict(config), "index": index, "scene_seed": scene_seed,
                   "trajectory_seed": traj_seed, "difficulty": difficulty,
                   "frames": config.frames_per_scene, "camera": dataclasses.asdict(camera),
                   "seconds": round(time.perf_counter() - t0, 2)}
        (tmp / MARKER).write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return root


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m smapkit.world.training", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--scenes", type=int, default=10, help="number of scenes")
    p.add_argument("--frames-per-scene", type=int, default=200, help="frames per scene")
    p.add_argument("--seed", type=int, default=0, help="master seed")
    p.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1)), help="processes")
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--fps", type=float, default=10.0, help="frame rate along the trajectory")
    p.add_argument("--format", choices=("jpg", "png"), default="jpg", help="colour image format")
    p.add_argument("--progress-interval", type=float, default=10.0,
                   help="seconds between two progress lines off a terminal")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    cfg = TrainingConfig(scenes=a.scenes, frames_per_scene=a.frames_per_scene, seed=a.seed,
                         width=a.width, height=a.height, fps=a.fps, image_format=a.format)
    t0 = time.perf_counter()
    write_training_set(a.out, cfg, workers=a.workers, progress=ProgressOptions(interval_s=a.progress_interval))
    log.info("wrote %d scenes to %s in %.1f s", a.scenes, a.out, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
