"""Synthetic visual-inertial sequences written in EuRoC's ASL layout, with a cache.

Layout of a sequence folder (``write_sequence``)::

    mav0/cam0/data/<ts>.png       raw camera images (RGB, or gray; distorted when asked)
    mav0/cam0/data.csv            #timestamp [ns],filename
    mav0/cam0/sensor.yaml         EuRoC camera yaml (T_BS, intrinsics, radial-tangential)
    mav0/imu0/data.csv            200 Hz gyro + accel, EuRoC header
    mav0/imu0/sensor.yaml         noise densities, rate_hz, T_BS = identity
    mav0/state_groundtruth_estimate0/data.csv   body pose, velocity, biases at the IMU rate
    mav0/depth0/data/<ts>.png     uint16 millimetres (0 = invalid), aligned with the
                                  UNDISTORTED cam0 intrinsics
    mav0/depth0/data.csv, mav0/depth0/sensor.yaml
    mav0/mesh0/data.ply           ground-truth mesh with vertex colours
    mav0/pointcloud0/data.ply     dense surface samples (about 1 per cm^2, capped)
    mav0/body.yaml
    smapkit_world.json            config, format version and summary (written last)

Camera timestamps coincide with every ``imu_rate / fps``-th IMU timestamp. A sequence is
written into a temporary sibling folder and renamed into place, so an interrupted run
never leaves a half sequence. ``ensure_sequence`` keys a cache folder by a hash of the
config and the format version and returns at once when the sequence exists and passes
:func:`verify_sequence` (marker, file sizes of its manifest, frames listed, PNGs not
truncated); a folder that fails it (left by a killed process or corrupted) is rendered again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from smapkit.core.progress import Progress
from smapkit.core.types import ImuNoise, PinholeCamera
from smapkit.io.atomic import atomic_path, remove_stale_temps
from smapkit.world.imu import simulate_imu
from smapkit.world.render import PhotometricConfig, PhotometricDrift, Renderer
from smapkit.world.scene import SceneConfig, generate_scene
from smapkit.world.trajectory import TrajectoryConfig, make_trajectory

log = logging.getLogger(__name__)

FORMAT_VERSION = 3
START_NS = 1_400_000_000_000_000_000
IMU_RATE_HZ = 200.0
MARKER = "smapkit_world.json"
POINTCLOUD_PER_M2 = 10_000
POINTCLOUD_MAX = 300_000


@dataclass(frozen=True)
class SequenceConfig:
    """One synthetic sequence.

    Attributes:
        scene_seed / trajectory_seed: seeds of the room and of the path (and the noise).
        difficulty: ``easy`` / ``medium`` / ``difficult`` (see ``trajectory.LEVELS``).
        duration_s: seconds of camera frames; frames at ``k / fps``.
        width / height / fps: camera resolution and rate (``200 / fps`` must be an integer).
        gray: write 8-bit gray images instead of RGB.
        distortion: radial-tangential ``(k1, k2, p1, p2)`` of the raw images; empty = none.
        imu_noise: add EuRoC-level white noise and bias random walks.
        motion_blur: blur along the image motion over the renderer's shutter time.
        scene: room generator settings.
    """

    scene_seed: int = 0
    trajectory_seed: int = 0
    difficulty: str = "easy"
    duration_s: float = 15.0
    width: int = 512
    height: int = 384
    fps: float = 20.0
    gray: bool = False
    distortion: tuple = ()
    imu_noise: bool = True
    motion_blur: bool = False
    scene: SceneConfig = SceneConfig()


def sequence_camera(config: SequenceConfig) -> PinholeCamera:
    """Intrinsics of cam0: EuRoC's field of view and principal-point offset, scaled."""
    w, h = config.width, config.height
    f = 0.6099 * w
    return PinholeCamera(w, h, f, f, 0.4883 * w, 0.5175 * h, tuple(float(d) for d in config.distortion))


def _canonical(value):
    """A config as plain JSON values, each float field a float (``duration_s=600`` and
    ``600.0`` are one sequence)."""
    if dataclasses.is_dataclass(value):
        out = {}
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            if f.type in (float, "float") and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            out[f.name] = _canonical(v)
        return out
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def config_hash(config: SequenceConfig) -> str:
    """12 hex digits identifying the config and the format version."""
    blob = json.dumps({"format": FORMAT_VERSION, "config": _canonical(config)}, sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:12]


def sequence_name(config: SequenceConfig) -> str:
    """Cache folder name, e.g. ``easy-s0-t0-512x384-<hash>``."""
    return (f"{config.difficulty}-s{config.scene_seed}-t{config.trajectory_seed}-"
            f"{config.width}x{config.height}-{config_hash(config)}")


def default_cache_dir() -> Path:
    """``$SMAPKIT_CACHE`` or ``~/.cache/smapkit``."""
    env = os.environ.get("SMAPKIT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "smapkit"


def ensure_sequence(config: SequenceConfig = SequenceConfig(), cache_dir: Path | None = None) -> Path:
    """Path of the cached sequence ``<cache>/world/<name>``, writing it first if absent."""
    import fcntl

    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / "world" / sequence_name(config)
    if (path / MARKER).is_file() and verify_sequence(path) is None:
        log.info("synthetic sequence cached at %s", path)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    # one writer per sequence: parallel runs (e.g. a joblib multirun) wait for the first
    locks = path.parent.parent / "locks"  # beside world/, so world/ holds only sequences
    locks.mkdir(exist_ok=True)
    with open(locks / f"{path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        problem = verify_sequence(path) if path.exists() else "absent"
        if problem is None:                # another process finished it while we waited
            return path
        remove_stale_temps(path.parent, path.name)
        if path.exists():                  # half-written or corrupt: never read it, rewrite it
            log.warning("synthetic sequence cache %s is incomplete or corrupt (%s); rendering it again",
                        path, problem)
            shutil.rmtree(path)
        return write_sequence(config, path)


def write_sequence(config: SequenceConfig, root: Path) -> Path:
    """Render and write one sequence to ``root`` (atomically); returns ``root``.

    Raises:
        FileExistsError: ``root`` exists and is not empty.
        ValueError: ``200 / fps`` is not an integer.
    """
    root = Path(root)
    if root.exists() and any(root.iterdir()):
        raise FileExistsError(f"{root} exists and is not empty")
    with atomic_path(root, overwrite=False) as tmp:   # only an empty folder is replaced
        _write(config, tmp, root.name)
    log.info("wrote synthetic sequence %s", root)
    return root


PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the IEND chunk every complete PNG ends with


def verify_sequence(root: Path) -> str | None:
    """Why the cached sequence at ``root`` must not be read (None: complete).

    Checks, without decoding images: the marker is readable JSON of this format; every
    file in its manifest exists with its recorded size (sequences written before manifests
    existed: every frame listed in ``data.csv`` exists); every PNG ends with the IEND chunk,
    so a truncated image is caught.
    """
    root = Path(root)
    try:
        summary = json.loads((root / MARKER).read_text())
    except (OSError, ValueError) as exc:
        return f"{MARKER} unreadable ({type(exc).__name__})"
    if summary.get("format_version") != FORMAT_VERSION:
        return f"format {summary.get('format_version')}, expected {FORMAT_VERSION}"
    manifest = summary.get("files")
    if manifest is not None:
        for rel, size in manifest.items():
            try:
                actual = (root / rel).stat().st_size
            except OSError:
                return f"{rel} is missing"
            if actual != size:
                return f"{rel} has {actual} bytes, {size} expected"
    pngs = []
    for sensor in ("cam0", "depth0"):
        try:
            rows = (root / "mav0" / sensor / "data.csv").read_text().splitlines()[1:]
        except OSError:
            return f"mav0/{sensor}/data.csv is missing"
        names = [r.split(",")[1].strip() for r in rows if "," in r]
        if len(names) != summary.get("frames"):
            return f"mav0/{sensor}/data.csv lists {len(names)} frames, {summary.get('frames')} expected"
        pngs += [root / "mav0" / sensor / "data" / n for n in names]
    for png in pngs:
        try:
            with open(png, "rb") as f:
                f.seek(-len(PNG_END), os.SEEK_END)
                if f.read() != PNG_END:
                    return f"{png.relative_to(root)} is truncated"
        except OSError:
            return f"{png.relative_to(root)} is missing or unreadable"
    return None


# --- writing ------------------------------------------------------------------------------

def _write(config: SequenceConfig, root: Path, name: str) -> None:
    stride = IMU_RATE_HZ / config.fps
    if abs(stride - round(stride)) > 1e-9 or stride < 1:
        raise ValueError(f"fps must divide {IMU_RATE_HZ:g} Hz, got {config.fps}")
    stride = int(round(stride))
    if len(config.distortion) not in (0, 4):
        raise ValueError(f"distortion must be () or (k1, k2, p1, p2), got {config.distortion}")
    t_start = time.perf_counter()
    mav = root / "mav0"
    scene = generate_scene(seed=config.scene_seed, config=config.scene)
    traj = make_trajectory(scene, TrajectoryConfig(difficulty=config.difficulty,
                                                   duration_s=config.duration_s),
                           seed=config.trajectory_seed)
    camera = sequence_camera(config)
    body_T_cam = traj.body_T_cam
    noise = ImuNoise() if config.imu_noise else None
    imu_rng = np.random.default_rng([config.scene_seed, config.trajectory_seed, 1])
    stamps, gyro, accel, bg, ba = simulate_imu(traj, START_NS, config.duration_s, noise, imu_rng,
                                               rate_hz=IMU_RATE_HZ)
    t_imu = (stamps - START_NS) * 1e-9
    n_frames = int(np.floor(config.duration_s * config.fps + 1e-9))
    frame_idx = np.arange(n_frames) * stride
    frame_ts = stamps[frame_idx]

    _write_imu(mav, stamps, gyro, accel, noise)
    _write_groundtruth(mav, traj, t_imu, stamps, bg, ba)
    _write_yaml(mav / "body.yaml", ["comment: smapkit synthetic rig (body = imu0)"])
    _write_camera_yaml(mav / "cam0" / "sensor.yaml", "VI-Sensor-like cam0 (synthetic)", camera,
                       body_T_cam, config.fps)
    _write_camera_yaml(mav / "depth0" / "sensor.yaml",
                       "ground-truth depth, uint16 millimetres (0 = invalid), aligned with the "
                       "UNDISTORTED cam0 image", camera.undistorted(), body_T_cam, config.fps,
                       extra=["depth_scale: 0.001  # metres per unit"], sensor_type="depth")
    mesh = scene.mesh()
    _write_mesh(mav / "mesh0" / "data.ply", mesh)
    pc_rng = np.random.default_rng([config.scene_seed, 3])
    _write_pointcloud(mav / "pointcloud0" / "data.ply", mesh, pc_rng)

    photometric = PhotometricConfig(motion_blur=config.motion_blur)
    renderer = Renderer(scene, photometric)
    render_rng = np.random.default_rng([config.scene_seed, config.trajectory_seed, 2])
    drift = PhotometricDrift(photometric, np.random.default_rng([config.scene_seed, config.trajectory_seed, 4]))
    distort = _Distorter(camera) if config.distortion else None
    (mav / "cam0" / "data").mkdir(parents=True, exist_ok=True)
    (mav / "depth0" / "data").mkdir(parents=True, exist_ok=True)
    low_depth = 0
    progress = Progress(n_frames, f"rendering {name}", "frame")  # a bar on a terminal, else log lines
    for i, (k, ts) in enumerate(zip(frame_idx, frame_ts)):
        t = t_imu[k]
        image, depth = _render_frame(renderer, traj, camera, t, config, distort, render_rng, drift(t - t_imu[0]))
        if config.gray:
            image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        else:
            image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        _imwrite(mav / "cam0" / "data" / f"{ts}.png", image)
        _imwrite(mav / "depth0" / "data" / f"{ts}.png", depth_to_mm(depth))
        low_depth += int((depth > 0).mean() < 0.9)
        progress.update()
    progress.close()
    names = "\n".join(f"{ts},{ts}.png" for ts in frame_ts)
    for sensor in ("cam0", "depth0"):
        (mav / sensor / "data.csv").write_text(f"#timestamp [ns],filename\n{names}\n")
    summary = {"format_version": FORMAT_VERSION, "config": dataclasses.asdict(config),
               "frames": n_frames, "imu_samples": int(len(stamps)),
               "camera": dataclasses.asdict(camera), "trajectory": traj.stats(),
               "frames_under_90pct_valid_depth": low_depth,
               "seconds": round(time.perf_counter() - t_start, 2),
               "files": {str(f.relative_to(root)): f.stat().st_size
                         for f in sorted(root.rglob("*")) if f.is_file()}}
    (root / MARKER).write_text(json.dumps(summary, indent=2, default=str) + "\n")


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """HxW float32 metres -> uint16 millimetres (0 stays invalid, beyond 65.535 m -> 0)."""
    mm = np.round(np.nan_to_num(depth, nan=0.0, posinf=0.0) * 1000.0)
    mm[(mm < 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _render_frame(renderer, traj, camera: PinholeCamera, t: float, config: SequenceConfig,
                  distort, rng, drift: tuple[float, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """RGB (raw: distorted if asked, blurred if asked) and undistorted depth at time t."""
    render_cam = distort.canvas if distort is not None else camera.undistorted()
    twist = traj.camera_twist_world(t) if config.motion_blur else None
    rgb, depth = renderer.render(render_cam, traj.camera_pose(t), rng=rng, velocity_world_T_cam=twist,
                                 drift=drift)
    if distort is None:
        return rgb, depth
    return distort.image(rgb), distort.crop_depth(depth)


def undistort_points_exactly(pts: np.ndarray, K: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Normalised undistorted coordinates (N, 1, 2) of pixels ``pts`` (N, 1, 2), iterated to
    convergence (OpenCV's default 5 iterations leave pixels of error at strong distortion).
    OpenCV 5 takes the criteria in ``undistortPoints``; 4.x has ``undistortPointsIter``."""
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    if hasattr(cv2, "undistortPointsIter"):
        return cv2.undistortPointsIter(pts, K, distortion, None, None, criteria)
    return cv2.undistortPoints(pts, K, distortion, criteria=criteria)


class _Distorter:
    """Makes raw distorted images: renders a larger undistorted canvas (same focal length,
    integer-shifted principal point) and remaps it through the radial-tangential model."""

    def __init__(self, camera: PinholeCamera) -> None:
        self.camera = camera
        w, h = camera.width, camera.height
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pts = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)
        und = undistort_points_exactly(pts, camera.K, np.asarray(camera.distortion, np.float64))
        x, y = und[:, 0, 0], und[:, 0, 1]
        uu = camera.fx * x + camera.cx
        vu = camera.fy * y + camera.cy
        self.ox = int(np.ceil(max(0.0, -uu.min()))) + 1
        self.oy = int(np.ceil(max(0.0, -vu.min()))) + 1
        cw = int(np.ceil(max(w, uu.max() + 1) + self.ox)) + 1
        chh = int(np.ceil(max(h, vu.max() + 1) + self.oy)) + 1
        self.canvas = PinholeCamera(cw, chh, camera.fx, camera.fy, camera.cx + self.ox,
                                    camera.cy + self.oy)
        self.map_x = (uu + self.ox).reshape(h, w).astype(np.float32)
        self.map_y = (vu + self.oy).reshape(h, w).astype(np.float32)

    def image(self, canvas_rgb: np.ndarray) -> np.ndarray:
        return cv2.remap(canvas_rgb, self.map_x, self.map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REFLECT)

    def crop_depth(self, canvas_depth: np.ndarray) -> np.ndarray:
        """Depth of the undistorted cam0 image: a crop of the canvas."""
        h, w = self.camera.height, self.camera.width
        return canvas_depth[self.oy:self.oy + h, self.ox:self.ox + w].copy()


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def _write_yaml(path: Path, lines: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("%YAML:1.0\n" + "\n".join(lines) + "\n")


def _t_bs_lines(T: np.ndarray) -> list[str]:
    rows = [", ".join(_fmt(v) for v in T[r]) for r in range(4)]
    return ["T_BS:", "  cols: 4", "  rows: 4",
            "  data: [" + ",\n         ".join(rows) + "]"]


def _write_camera_yaml(path: Path, comment: str, camera: PinholeCamera, body_T_cam: np.ndarray,
                       fps: float, extra: list[str] = (), sensor_type: str = "camera") -> None:
    d = list(camera.distortion[:4]) + [0.0] * (4 - len(camera.distortion[:4]))
    lines = ["# General sensor definitions.", f"sensor_type: {sensor_type}", f"comment: {comment}", "",
             "# Sensor extrinsics wrt. the body-frame.", *_t_bs_lines(body_T_cam), "",
             "# Camera specific definitions.", f"rate_hz: {fps:g}",
             f"resolution: [{camera.width}, {camera.height}]", "camera_model: pinhole",
             f"intrinsics: [{_fmt(camera.fx)}, {_fmt(camera.fy)}, {_fmt(camera.cx)}, {_fmt(camera.cy)}]"
             " #fu, fv, cu, cv",
             "distortion_model: radial-tangential",
             f"distortion_coefficients: [{', '.join(_fmt(v) for v in d)}]", *extra]
    _write_yaml(path, lines)


def _write_imu(mav: Path, stamps, gyro, accel, noise: ImuNoise | None) -> None:
    n = noise or ImuNoise()
    lines = ["#Default imu sensor yaml file", "sensor_type: imu", "comment: synthetic IMU "
             + ("(EuRoC ADIS16448 noise levels)" if noise else "(noiseless; densities are nominal)"),
             "", "# Sensor extrinsics wrt. the body-frame.", *_t_bs_lines(np.eye(4)),
             f"rate_hz: {IMU_RATE_HZ:g}", "", "# inertial sensor noise model parameters (static)",
             f"gyroscope_noise_density: {n.gyro_noise_density:.4e}     # [ rad / s / sqrt(Hz) ]",
             f"gyroscope_random_walk: {n.gyro_random_walk:.4e}       # [ rad / s^2 / sqrt(Hz) ]",
             f"accelerometer_noise_density: {n.accel_noise_density:.4e}  # [ m / s^2 / sqrt(Hz) ]",
             f"accelerometer_random_walk: {n.accel_random_walk:.4e}    # [ m / s^3 / sqrt(Hz) ]"]
    _write_yaml(mav / "imu0" / "sensor.yaml", lines)
    header = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
    _write_csv(mav / "imu0" / "data.csv", header, stamps, np.hstack([gyro, accel]))


def _write_groundtruth(mav: Path, traj, t_imu, stamps, bg, ba) -> None:
    T = traj.pose(t_imu)
    q_xyzw = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    q_wxyz = np.column_stack([q_xyzw[:, 3], q_xyzw[:, :3]])
    q_wxyz[q_wxyz[:, 0] < 0] *= -1
    values = np.hstack([T[:, :3, 3], q_wxyz, traj.velocity_world(t_imu), bg, ba])
    header = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
              "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
              "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
              "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]")
    _write_csv(mav / "state_groundtruth_estimate0" / "data.csv", header, stamps, values)


def _write_csv(path: Path, header: str, stamps: np.ndarray, values: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    body = "\n".join(f"{ts}," + ",".join(f"{v:.17g}" for v in row) for ts, row in zip(stamps, values))
    path.write_text(header + "\n" + body + "\n")


def _o3d_mesh(mesh):
    from smapkit.core.o3d import open3d
    o3d = open3d()
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
                                  o3d.utility.Vector3iVector(np.asarray(mesh.triangles, np.int32)))
    if mesh.vertex_colors is not None:
        m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(mesh.vertex_colors, np.float64))
    return o3d, m


def _write_mesh(path: Path, mesh) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    o3d, m = _o3d_mesh(mesh)
    if not o3d.io.write_triangle_mesh(str(path), m, write_ascii=False, compressed=False):
        raise OSError(f"could not write {path}")


def sample_surface(mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
    """``n`` points uniform by area on a :class:`smapkit.core.types.Mesh`: (n, 3) points and
    (n, 3) colours in [0, 1] (None when the mesh has none)."""
    v = np.asarray(mesh.vertices, np.float64)
    tri = np.asarray(mesh.triangles, np.int64)
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    pick = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)                    # barycentric weights
    pts = np.einsum("nk,nkd->nd", w, v[tri[pick]])
    cols = None
    if mesh.vertex_colors is not None:
        vc = np.asarray(mesh.vertex_colors, np.float64)
        cols = np.einsum("nk,nkd->nd", w, vc[tri[pick]])
    return pts, cols


def _write_pointcloud(path: Path, mesh, rng: np.random.Generator) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    v = np.asarray(mesh.vertices, np.float64)
    tri = np.asarray(mesh.triangles, np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]]), axis=1).sum()
    n = int(min(POINTCLOUD_MAX, max(1000, area * POINTCLOUD_PER_M2)))
    pts, cols = sample_surface(mesh, n, rng)
    from smapkit.core.o3d import open3d
    o3d = open3d()
    pc = o3d.t.geometry.PointCloud()                 # float32 xyz + uint8 rgb: 15 bytes a point
    pc.point.positions = o3d.core.Tensor(pts.astype(np.float32))
    if cols is not None:
        pc.point.colors = o3d.core.Tensor(np.clip(np.round(cols * 255), 0, 255).astype(np.uint8))
    if not o3d.t.io.write_point_cloud(str(path), pc):
        raise OSError(f"could not write {path}")
