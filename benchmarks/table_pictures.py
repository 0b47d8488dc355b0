"""Pictures of the table reports, drawn from finished run folders (``benchmarks/tables.py``):

- depth panels: per keyframe the image, the predicted depth, the depth rendered from the fused
  map, the ground truth and the absolute errors (colour scales fixed per panel, stated in
  the caption);
- meshes from one fixed viewpoint per dataset: every row's fused mesh, moved into the
  ground-truth frame by its trajectory alignment, and the ground-truth mesh when the dataset
  has one, ray-cast with ``smapkit.mapping.export.render_mesh_image`` (the run folders' ``mesh.png``
  renderer);
- trajectories against the ground truth: ``smapkit.mapping.export.plot_trajectory_png`` with the
  row's alignment (Sim3 for monocular rows).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from table_runs import slug

ERROR_MAX_M = 0.5   # error maps: black 0 m .. bright ERROR_MAX_M and beyond
TILE_W = 160        # width of one depth-panel tile (px)


def _png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {path}")


def _colour(values: np.ndarray, vmax: float, valid: np.ndarray, colormap: int) -> np.ndarray:
    """HxW values -> HxWx3 uint8 RGB, 0..vmax over the colour map, black where not ``valid``."""
    import cv2

    scaled = np.clip(np.nan_to_num(values) / max(vmax, 1e-6), 0, 1)
    rgb = cv2.cvtColor(cv2.applyColorMap((scaled * 255).astype(np.uint8), colormap), cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb


def _tile(rgb: np.ndarray, label: str) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    tile = cv2.resize(rgb, (TILE_W, max(1, round(h * TILE_W / w))), interpolation=cv2.INTER_NEAREST)
    (w, h), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.35, 1)
    cv2.rectangle(tile, (0, 0), (w + 5, h + 6), (0, 0, 0), -1)   # a dark box keeps the label readable
    cv2.putText(tile, label, (3, h + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _at(depth: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    if depth.shape == shape:
        return depth
    return cv2.resize(depth, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)


def frames_at(dataset, timestamps: set[int]) -> dict[int, object]:
    """The dataset's frames (image, ground-truth depth and pose) at ``timestamps``."""
    found = {}
    for frame in dataset:
        if frame.timestamp_ns in timestamps:
            found[frame.timestamp_ns] = frame
            if len(found) == len(timestamps):
                break
    return found


def depth_panel(run_dir: Path, frames: dict, out_png: Path, count: int = 3, depth_scale: float = 1.0) -> list[int]:
    """Write ``out_png``: ``count`` keyframes (evenly spread) of the run, one row each:
    image | depth | fused (when rendered) | ground truth | |depth - GT| | |fused - GT|.
    Depth and GT share one scale (0 .. the 99th GT percentile), errors 0 .. ERROR_MAX_M.
    Returns the keyframe timestamps drawn ([] when the run has no keyframe with GT depth)."""
    import cv2

    from smapkit.io.depth import read_depth_png

    run_dir = Path(run_dir)
    stamps = sorted(int(p.stem) for p in (run_dir / "keyframes" / "depth").glob("*.npy"))
    stamps = [t for t in stamps if t in frames and frames[t].gt_depth is not None]
    if not stamps:
        return []
    picked = [stamps[i] for i in sorted(set(np.linspace(0, len(stamps) - 1, min(count, len(stamps))).round().astype(int)))]
    rows = []
    for ts in picked:
        frame = frames[ts]
        gt = frame.gt_depth.astype(np.float32)
        depth = _at(np.load(run_dir / "keyframes" / "depth" / f"{ts}.npy").astype(np.float32), gt.shape) * depth_scale
        fused_path = run_dir / "keyframes" / "fused" / f"{ts}.png"
        fused = _at(read_depth_png(fused_path), gt.shape) * depth_scale if fused_path.is_file() else None
        vmax = float(np.percentile(gt[gt > 0], 99)) if (gt > 0).any() else 5.0
        image = frame.image if frame.image.ndim == 3 else np.repeat(frame.image[..., None], 3, axis=2)
        tiles = [_tile(image, f"frame {frame.index}"),
                 _tile(_colour(depth, vmax, depth > 0, cv2.COLORMAP_TURBO), "depth")]
        if fused is not None:
            tiles.append(_tile(_colour(fused, vmax, fused > 0, cv2.COLORMAP_TURBO), "fused"))
        tiles.append(_tile(_colour(gt, vmax, gt > 0, cv2.COLORMAP_TURBO), f"GT (0-{vmax:.1f} m)"))
        for name, d in (("depth", depth), ("fused", fused)):
            if d is not None:
                tiles.append(_tile(_colour(np.abs(d - gt), ERROR_MAX_M, (d > 0) & (gt > 0), cv2.COLORMAP_INFERNO),
                                   f"|{name}-GT| (0-{ERROR_MAX_M} m)"))
        rows.append(np.concatenate(tiles, axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 2), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    _png(out_png, np.concatenate(rows, axis=0))
    return picked


def _keyframes(run_dir: Path) -> list:
    """The run's keyframe records sorted by time ([] when it wrote none)."""
    from smapkit.core.errors import SmapkitError
    from smapkit.io.depth import read_keyframes

    try:
        return sorted(read_keyframes(Path(run_dir) / "keyframes"), key=lambda k: k.timestamp_ns)
    except (SmapkitError, OSError):
        return []


def _trajectory(run_dir: Path):
    """``(estimate, ground truth)`` of a run folder, each ``(ts_ns (N,), world_T_cam (N, 4, 4))``
    or None; the estimate from the first keyframe on (before it the tracker initialises and
    its poses are placeholders)."""
    from smapkit.io.trajectory import read_tum_trajectory

    est_path, gt_path = Path(run_dir) / "trajectory.txt", Path(run_dir) / "groundtruth.txt"
    est = read_tum_trajectory(est_path) if est_path.is_file() else None
    gt = read_tum_trajectory(gt_path) if gt_path.is_file() else None
    keyframes = _keyframes(run_dir)
    if est is not None and keyframes:
        keep = est[0] >= min(k.timestamp_ns for k in keyframes)
        est = (est[0][keep], est[1][keep])
    return est, gt


def alignment_of(run_dir: Path, align: str):
    """The similarity that moves the run's map into the ground-truth frame: its keyframe poses
    (those the map was fused with) aligned to the GT poses (``align``: se3 or sim3); None
    without ground truth or with fewer than 3 keyframes."""
    from smapkit.core.errors import SmapkitError
    from smapkit.evaluation.trajectory import align_trajectories

    _, gt = _trajectory(run_dir)
    keyframes = _keyframes(run_dir)
    if gt is None or not len(gt[0]) or len(keyframes) < 3:
        return None
    ts = np.array([k.timestamp_ns for k in keyframes], np.int64)
    poses = np.stack([k.world_T_cam for k in keyframes])
    try:
        return align_trajectories(ts, poses, gt[0], gt[1], align)
    except SmapkitError:
        return None


def trajectory_plot(run_dir: Path, out_png: Path, align: str, up) -> bool:
    """Write the run's trajectory (from its first keyframe on) against its ground truth
    (``align``: se3 or sim3) with ``smapkit.mapping.export.plot_trajectory_png``."""
    from smapkit.mapping.export import plot_trajectory_png

    est, gt = _trajectory(run_dir)
    if est is None or not len(est[0]):
        return False
    out_png.parent.mkdir(parents=True, exist_ok=True)
    plot_trajectory_png(out_png, est, gt, np.asarray(up, np.float64), align)
    return True


def fixed_view(world_T_cam: np.ndarray, width: int = 320, height: int = 240, fov_deg: float = 100.0):
    """``(camera, world_T_cam)``: a wide-angle camera at a ground-truth pose (the middle of the
    dataset's ground-truth trajectory), one viewpoint for every row of a dataset."""
    from smapkit.core.types import PinholeCamera

    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    return PinholeCamera(width, height, f, f, (width - 1) / 2, (height - 1) / 2), np.asarray(world_T_cam, np.float64)


def mesh_tile(label: str, mesh_path: Path, alignment, view, out_png: Path) -> bool:
    """Write ``out_png``: the mesh (moved into the GT frame by ``alignment`` when given)
    rendered from ``view`` with the run folders' ``mesh.png`` renderer, labelled."""
    import cv2

    from smapkit.io.ply import read_mesh_ply
    from smapkit.mapping.export import render_mesh_image
    from smapkit.core.types import Mesh

    if view is None or not Path(mesh_path).is_file():
        return False
    mesh = read_mesh_ply(mesh_path)
    if alignment is not None:
        mesh = Mesh(alignment.apply_points(mesh.vertices), mesh.triangles, mesh.vertex_colors)
    image = render_mesh_image(mesh, *view)
    cv2.putText(image, label[:48], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    _png(out_png, image)
    return True


def add_pictures(rows: list[dict], out_dir: Path, folder: str, trajectories: bool) -> dict:
    """Pictures of the ok ``rows`` (dicts with dataset, row, run_dir, overrides, metrics) into
    ``out_dir/folder``: per row a depth panel, its mesh from the dataset's fixed viewpoint and
    (``trajectories``) its trajectory; their paths relative to ``out_dir`` go into
    ``row["pictures"]``. Returns ``{dataset: {"gt_mesh": path}}`` for datasets with a GT mesh."""
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.runner import build_dataset

    per_dataset: dict = {}
    for ds in dict.fromkeys(r["dataset"] for r in rows):
        mine = [r for r in rows if r["dataset"] == ds and r["status"] == "ok" and Path(r["run_dir"]).is_dir()]
        if not mine:
            continue
        dataset = build_dataset(compose_config(mine[0]["overrides"]))
        gt = dataset.groundtruth_trajectory()
        view = fixed_view(gt[1][len(gt[0]) // 2]) if gt is not None and len(gt[0]) else None
        gravity = np.asarray(getattr(dataset.rig, "gravity_world", (0.0, 0.0, -9.81)), np.float64)
        up = -gravity if np.linalg.norm(gravity) > 0 else np.array([0.0, 0.0, 1.0])
        stamps = {int(p.stem) for r in mine for p in (Path(r["run_dir"]) / "keyframes" / "depth").glob("*.npy")}
        frames = frames_at(dataset, stamps)
        base = Path(out_dir) / folder
        gt_mesh = Path(getattr(dataset, "sequence_path", "") or "/nonexistent") / "mav0" / "mesh0" / "data.ply"
        if mesh_tile("ground truth", gt_mesh, None, view, base / f"{slug(ds)}_gt_mesh.png"):
            per_dataset[ds] = {"gt_mesh": f"{folder}/{slug(ds)}_gt_mesh.png"}
        for r in mine:
            run_dir, stem = Path(r["run_dir"]), slug(f"{ds}_{r['row']}") + (f"_run{r['run']}" if "run" in r else "")
            align = (r["metrics"].get("trajectory") or {}).get("align", "se3")
            alignment = alignment_of(run_dir, align)
            scale = alignment.scale if (alignment is not None and align == "sim3") else 1.0
            pics = {}
            if depth_panel(run_dir, frames, base / f"{stem}_depth.png", depth_scale=scale):
                pics["depth"] = f"{folder}/{stem}_depth.png"
            if mesh_tile(r["row"], run_dir / "mesh.ply", alignment, view, base / f"{stem}_mesh.png"):
                pics["mesh"] = f"{folder}/{stem}_mesh.png"
            if trajectories and trajectory_plot(run_dir, base / f"{stem}_trajectory.png", align, up):
                pics["trajectory"] = f"{folder}/{stem}_trajectory.png"
            r["pictures"] = pics
    return per_dataset


def pictures_markdown(rows: list[dict], per_dataset: dict) -> list[str]:
    """The report's picture section: per dataset a table of meshes (and trajectories), then the
    depth panels."""
    lines = []
    for ds in dict.fromkeys(r["dataset"] for r in rows):
        mine = [r for r in rows if r.get("pictures")]
        mine = [r for r in mine if r["dataset"] == ds]
        if not mine:
            continue
        lines += [f"**{ds}**", ""]
        gt = (per_dataset.get(ds) or {}).get("gt_mesh")
        has_traj = any("trajectory" in r["pictures"] for r in mine)
        lines += ["| row | mesh (fixed viewpoint, GT frame) |" + (" trajectory vs GT |" if has_traj else ""),
                  "|---|---|" + ("---|" if has_traj else "")]
        if gt:
            lines.append(f"| ground truth | ![gt]({gt}) |" + (" |" if has_traj else ""))
        for r in mine:
            p = r["pictures"]
            lines.append(f"| {r['row']} | " + (f"![mesh]({p['mesh']})" if "mesh" in p else "no mesh") + " |"
                         + ((f" ![trajectory]({p['trajectory']}) |" if "trajectory" in p else " - |") if has_traj else ""))
        lines.append("")
        for r in mine:
            if "depth" in r["pictures"]:
                lines += [f"{r['row']}: image | depth | fused | GT | errors", "", f"![depth]({r['pictures']['depth']})", ""]
    if not lines:
        return []
    return ["## Pictures", "",
            "Depth panels: per keyframe the image, the predicted depth, the depth rendered from the fused map, the "
            f"ground truth (one colour scale, 0 to the 99th GT percentile) and the absolute errors (0 to {ERROR_MAX_M} m; "
            "black: no depth). Meshes: each row's fused mesh moved into the ground-truth frame by its trajectory "
            "alignment, seen from one fixed wide-angle viewpoint per dataset (the middle ground-truth pose).", "", *lines]
