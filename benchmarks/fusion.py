"""Fusion benchmark: fuser=torch_tsdf against fuser=open3d, on the same inputs in one run.

Sections (each writes its part of ``fusion.json`` / ``fusion.md`` in ``--out``):

- speed: integration per frame (median, interleaved frame by frame so both fusers see the
  same machine load) and a full mesh extraction, on the synthetic default's ground-truth
  depth (512x384) and the real HoloLens sensor depth (540x360), at full and half
  resolution (half = the MVS resolution of a network), 0.02 m voxels (CPU defaults);
- long: a long synthetic camera path (10 minutes; ``--quick``: 1 minute), one keyframe per
  second at 256x192, a mesh every 5 keyframes as in the paper: time of torch_tsdf's
  incremental extraction against a full re-mesh and against Open3D's extraction, and the
  memory of the map;
- agreement: the two fusers' meshes of the same depth agree at 1 cm (F-score); fused
  ground-truth depth against the synthetic world's true surface at 5 cm;
- fused: with today's plane-sweep depth on ground-truth poses (one pipeline pass per dataset,
  recorded and fused again by every fuser variant), AbsDiff of the depth rendered from the
  fused map against the per-keyframe MVS depth, on the synthetic default and the HoloLens frames, and mesh
  scores (HoloLens against the reference fused from its sensor depth).

    python benchmarks/fusion.py [--quick] [--sections speed,long,agreement,fused] [--out DIR]
"""
from __future__ import annotations

import argparse
import datetime
import json
import logging
import os
import platform
import resource
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: see tests/conftest.py

import numpy as np  # noqa: E402
import torch  # noqa: E402

from smapkit.core.types import Mesh  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HOLOLENS = ROOT.parent / "shared" / "data" / "hololens_office"
log = logging.getLogger("fusion-benchmark")


def fusers(voxel: float = 0.02, **torch_options):
    from smapkit_plugins.fusers.open3d_tsdf import Open3DFuser, Open3DFuserConfig
    from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig, TorchTSDFFuser

    return {"open3d": Open3DFuser(Open3DFuserConfig(voxel_size=voxel)),
            "torch_tsdf": TorchTSDFFuser(TorchTSDFConfig(voxel_size=voxel, **torch_options))}


def synthetic_frames(stride: int, limit: int | None = None):
    from smapkit.datasets.synthetic import SyntheticConfig, SyntheticDataset

    ds = SyntheticDataset(SyntheticConfig(stride=stride, max_frames=limit))
    return list(ds), ds


def hololens_frames(stride: int = 1):
    from smapkit.datasets.folder import FolderConfig, FolderDataset

    if not HOLOLENS.is_dir():
        return None, None
    ds = FolderDataset(FolderConfig(path=str(HOLOLENS)))
    return [f for f in ds if f.index % stride == 0], ds


def _half(frame):
    import cv2

    cam = frame.camera.scaled(frame.camera.width // 2, frame.camera.height // 2)
    depth = cv2.resize(frame.gt_depth, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
    return depth, frame.image, cam, frame.gt_world_T_cam


# --- speed -------------------------------------------------------------------------------
def bench_speed(frames, label: str) -> list[dict]:
    rows = []
    for scale in ("full", "half"):
        inputs = [(f.gt_depth, f.image, f.camera, f.gt_world_T_cam) if scale == "full" else _half(f)
                  for f in frames]
        fs = fusers()
        times = {k: [] for k in fs}
        for item in inputs:
            for name, fuser in fs.items():
                t0 = time.perf_counter()
                fuser.integrate(*item)
                times[name].append((time.perf_counter() - t0) * 1e3)
        row = {"data": label, "size": f"{inputs[0][2].width}x{inputs[0][2].height}", "frames": len(inputs)}
        for name, fuser in fs.items():
            t0 = time.perf_counter()
            mesh = fuser.extract_mesh()
            row[f"{name}_mesh_ms"] = round((time.perf_counter() - t0) * 1e3, 1)
            row[f"{name}_integrate_ms"] = round(float(np.median(times[name][2:])), 1)
            row[f"{name}_triangles"] = int(len(mesh.triangles))
        row["ratio"] = round(row["torch_tsdf_integrate_ms"] / row["open3d_integrate_ms"], 2)
        rows.append(row)
        log.info("speed %s", row)
    return rows


# --- long sequence -----------------------------------------------------------------------
def long_sequence_inputs(seconds: float, keyframe_hz: float = 1.0, width: int = 256, height: int = 192):
    """Depth of a long synthetic camera path, ray-cast from the world's mesh."""
    from smapkit.core.o3d import open3d
    from smapkit.core.geometry import raycast_depth
    from smapkit.world.scene import generate_scene
    from smapkit.world.sequence import SequenceConfig, sequence_camera
    from smapkit.world.trajectory import TrajectoryConfig, make_trajectory

    o3d = open3d()
    scene = generate_scene(seed=0)
    traj = make_trajectory(scene, TrajectoryConfig(difficulty="easy", duration_s=seconds), seed=0)
    camera = sequence_camera(SequenceConfig(width=width, height=height))
    mesh = scene.mesh()
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(mesh.vertices, np.float32)),
                     o3d.core.Tensor(np.ascontiguousarray(mesh.triangles, np.uint32)))
    image = np.full((height, width, 3), 128, np.uint8)
    for t in np.arange(0.0, seconds, 1.0 / keyframe_hz):
        pose = traj.camera_pose(float(t))
        yield raycast_depth(rc, camera, pose), image, camera, pose


def bench_long(seconds: float, full_every: int, tolerance: float = 0.005) -> dict:
    """Both fusers on one long path; torch_tsdf twice: exact incremental meshing and with
    ``mesh_tolerance``."""
    from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig, TorchTSDFFuser
    from smapkit_plugins.fusers.torch_tsdf.meshing import IncrementalMesher

    fs = fusers()
    fs["torch_tsdf tol"] = TorchTSDFFuser(TorchTSDFConfig(mesh_tolerance=tolerance))
    torch_names = ("torch_tsdf", "torch_tsdf tol")
    inc = {k: [] for k in torch_names}
    full, o3d_mesh, integ = [], [], {k: [] for k in fs}
    t_start = time.perf_counter()
    for i, item in enumerate(long_sequence_inputs(seconds), start=1):
        for name, fuser in fs.items():
            t0 = time.perf_counter()
            fuser.integrate(*item)
            integ[name].append((time.perf_counter() - t0) * 1e3)
        if i % 5:
            continue
        for name in torch_names:
            t0 = time.perf_counter()
            fs[name].extract_mesh()
            inc[name].append(((time.perf_counter() - t0) * 1e3, fs[name].mesher.last_remeshed))
        if (i // 5) % full_every == 0:
            grid = fs["torch_tsdf"].grid
            t0 = time.perf_counter()
            IncrementalMesher().extract(grid, full=True)  # its changes were consumed just above
            full.append(((time.perf_counter() - t0) * 1e3, i))
            t0 = time.perf_counter()
            fs["open3d"]._mesh = None
            fs["open3d"].extract_mesh()
            o3d_mesh.append(((time.perf_counter() - t0) * 1e3, i))
            log.info("long: keyframe %d, %d blocks, incremental %s, full %.0f ms, open3d %.0f ms", i, len(grid),
                     {k: round(v[-1][0]) for k, v in inc.items()}, full[-1][0], o3d_mesh[-1][0])
    grid = fs["torch_tsdf"].grid
    exact = fs["torch_tsdf"].extract_mesh(full=True)
    tolerant = fs["torch_tsdf tol"].extract_mesh()
    from smapkit.evaluation.reference import mesh_agreement

    def stats(rows):
        ms = np.array([r[0] for r in rows])
        return {"median": round(float(np.median(ms)), 1), "p95": round(float(np.percentile(ms, 95)), 1),
                "max": round(float(ms.max()), 1),
                "median_last_quarter": round(float(np.median(ms[len(ms) * 3 // 4:])), 1),
                "median_blocks_remeshed": int(np.median([r[1] for r in rows]))}

    o3d_blocks = int(fs["open3d"]._grid.hashmap().size())
    return {
        "seconds": seconds, "keyframes": len(integ["open3d"]), "extractions": len(inc["torch_tsdf"]),
        "wall_s": round(time.perf_counter() - t_start, 1), "mesh_tolerance_m": tolerance,
        "incremental_ms": stats(inc["torch_tsdf"]), "incremental_tol_ms": stats(inc["torch_tsdf tol"]),
        "tolerant_vs_exact_1cm": mesh_agreement(tolerant, exact, 0.01, 200_000),
        "full_remesh_ms": [[round(ms, 1), kf] for ms, kf in full],
        "open3d_extract_ms": [[round(ms, 1), kf] for ms, kf in o3d_mesh],
        "integrate_ms_median": {k: round(float(np.median(v)), 1) for k, v in integ.items()},
        "blocks": len(grid), "triangles": int(len(exact.triangles)),
        "torch_tsdf_map_mb": round(grid.memory_bytes() / 2 ** 20, 1),
        "torch_tsdf_voxel_mb": round(len(grid) * grid.block_resolution ** 3 * 20 / 2 ** 20, 1),
        "open3d_blocks": o3d_blocks,
        "open3d_voxel_mb": round(o3d_blocks * 512 * 20 / 2 ** 20, 1),
        "process_peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


# --- agreement ---------------------------------------------------------------------------
def bench_agreement(frames, dataset) -> dict:
    from smapkit.evaluation.mesh import evaluate_mesh
    from smapkit.evaluation.reference import mesh_agreement

    fs = fusers()
    for f in frames:
        for fuser in fs.values():
            fuser.integrate(f.gt_depth, f.image, f.camera, f.gt_world_T_cam)
    meshes = {k: v.extract_mesh() for k, v in fs.items()}
    out = {"frames": len(frames), "voxel_m": 0.02,
           "torch_vs_open3d_1cm": mesh_agreement(meshes["torch_tsdf"], meshes["open3d"], 0.01, 200_000)}
    for name, mesh in meshes.items():
        out[f"{name}_vs_gt_5cm"] = evaluate_mesh(
            mesh, dataset.groundtruth_points(), n_samples=200_000, threshold=0.05,
            cameras=[f.camera for f in frames], world_T_cams=np.stack([f.gt_world_T_cam for f in frames]),
            depth_maps=[f.gt_depth for f in frames])
    return out


# --- fused vs per-keyframe depth -----------------------------------------------------------
class Recorder:
    """A stand-in fuser that records what the pipeline would fuse."""

    def __init__(self) -> None:
        self.items = []

    def integrate(self, depth, image, camera, world_T_cam, confidence=None) -> None:
        self.items.append((depth, image, camera, np.array(world_T_cam), confidence))

    def extract_mesh(self) -> Mesh:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))

    def render_depth(self, camera, world_T_cam):
        return np.zeros((camera.height, camera.width), np.float32)


def record_pipeline(overrides: list[str]):
    """Run tracking + MVS once; the keyframes with their MVS depth and what was fused."""
    from smapkit.mapping.config import compose_config
    from smapkit.mapping.pipeline import Pipeline
    from smapkit.mapping.runner import build_stage

    cfg = compose_config(overrides)
    stages = {g: build_stage(cfg, g)[1] for g in ("dataset", "tracker", "keyframes", "completer", "mvs")}
    recorder = Recorder()
    t0 = time.perf_counter()
    result = Pipeline(stages["dataset"], stages["tracker"], stages["keyframes"], stages["completer"],
                      stages["mvs"], recorder, parallel=False).run()
    log.info("recorded %d keyframes in %.0f s (%s)", len(recorder.items), time.perf_counter() - t0, overrides)
    return result, recorder, stages["dataset"]


FUSED_VARIANTS = {
    "open3d": ("open3d", {}),
    "torch_tsdf": ("torch_tsdf", {}),
    "torch_tsdf +confidence weights": ("torch_tsdf", {"confidence_weight": True}),
    "torch_tsdf +edges 0.05": ("torch_tsdf", {"edge_threshold": 0.05}),
    "torch_tsdf +confidence +edges": ("torch_tsdf", {"confidence_weight": True, "edge_threshold": 0.05}),
    "torch_tsdf +2 views (min_weight 1.5)": ("torch_tsdf", {"min_weight": 1.5}),
    "torch_tsdf +edges +2 views": ("torch_tsdf", {"edge_threshold": 0.05, "min_weight": 1.5}),
    "torch_tsdf +confidence +edges +2 views": ("torch_tsdf", {"confidence_weight": True, "edge_threshold": 0.05,
                                                              "min_weight": 1.0}),
    "open3d +edges 0.05": ("open3d", {"edge_threshold": 0.05}),
    "open3d +2 views": ("open3d", {"min_observations": 2}),
}


def bench_fused(label: str, overrides: list[str], reference_points) -> dict:
    from smapkit.evaluation.depth import DepthAccumulator
    from smapkit.evaluation.mesh import evaluate_mesh
    from smapkit_plugins.fusers.open3d_tsdf import Open3DFuser, Open3DFuserConfig
    from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig, TorchTSDFFuser

    result, recorder, dataset = record_pipeline(overrides)
    kfs = [m.keyframe for m in result.mapped]
    plain = DepthAccumulator()
    for m in result.mapped:
        plain.add(m.prediction.depth, m.gt_depth)     # the scorer's copy: stages never see it
    points, reference = reference_points(dataset)
    out = {"data": label, "keyframes": len(kfs), "reference": reference,
           "per_keyframe": {k: plain.result()[k] for k in ("abs_diff", "abs_rel", "valid_pred_fraction")},
           "variants": {}}
    seen = [m for m in result.mapped if m.gt_world_T_cam is not None and m.gt_depth is not None]
    for name, (kind, options) in FUSED_VARIANTS.items():
        fuser = (TorchTSDFFuser(replace(TorchTSDFConfig(), **options)) if kind == "torch_tsdf"
                 else Open3DFuser(replace(Open3DFuserConfig(), **options)))
        t0 = time.perf_counter()
        for item in recorder.items:
            fuser.integrate(*item[:4], confidence=item[4])
        fuse_ms = (time.perf_counter() - t0) * 1e3 / max(1, len(recorder.items))
        fused = DepthAccumulator()
        for m, kf in zip(result.mapped, kfs):
            fused.add(fuser.render_depth(kf.camera, kf.world_T_cam), m.gt_depth)
        res = fused.result()
        row = {"abs_diff": res["abs_diff"], "abs_rel": res["abs_rel"],
               "valid_pred_fraction": res["valid_pred_fraction"], "fusion_ms_per_keyframe": round(fuse_ms, 1)}
        mesh = fuser.extract_mesh()
        if points is not None and len(mesh.triangles):
            row["mesh"] = evaluate_mesh(mesh, points, n_samples=200_000, threshold=0.05,
                                        cameras=[m.keyframe.camera for m in seen],
                                        world_T_cams=np.stack([m.gt_world_T_cam for m in seen]),
                                        depth_maps=[m.gt_depth for m in seen])
        out["variants"][name] = row
        log.info("fused %s %s: %s", label, name, {k: v for k, v in row.items() if k != "mesh"})
    return out


REPLAY_VARIANTS = {
    "open3d": ("open3d", {}),
    "torch_tsdf": ("torch_tsdf", {}),
    "torch_tsdf +edges 0.05": ("torch_tsdf", {"edge_threshold": 0.05}),
    "torch_tsdf +2 views": ("torch_tsdf", {"min_weight": 1.5}),
    "torch_tsdf +map consistency": ("torch_tsdf", {"map_consistency": 0.9, "consistency_weight": 3.0}),
    "torch_tsdf +edges +2 views": ("torch_tsdf", {"edge_threshold": 0.05, "min_weight": 1.5}),
    "torch_tsdf +edges +consistency +2 views": ("torch_tsdf", {"edge_threshold": 0.05, "min_weight": 1.5,
                                                                "map_consistency": 0.9, "consistency_weight": 3.0}),
}


def bench_replay(run_dir: Path) -> dict:
    """Fuse the MVS depth a finished run wrote (``keyframes/depth``, millimetres) again with
    every variant; depth scored on all pixels and on the pixels the MVS depth covers."""
    from omegaconf import OmegaConf

    from smapkit.mapping.config import compose_config
    from smapkit.io.depth import read_keyframes
    from smapkit.evaluation.depth import DepthAccumulator
    from smapkit.evaluation.mesh import evaluate_mesh
    from smapkit.evaluation.reference import sensor_depth_reference
    from smapkit.mapping.runner import build_dataset
    from smapkit_plugins.fusers.open3d_tsdf import Open3DFuser, Open3DFuserConfig
    from smapkit_plugins.fusers.torch_tsdf.fuser import TorchTSDFConfig, TorchTSDFFuser

    overrides = list(OmegaConf.load(run_dir / ".hydra" / "overrides.yaml"))
    dataset = build_dataset(compose_config(overrides))
    records = {r.timestamp_ns: r for r in read_keyframes(run_dir / "keyframes")}
    frames = {f.timestamp_ns: f for f in dataset if f.timestamp_ns in records}
    kfs = [(records[ts], frames[ts]) for ts in sorted(frames)]
    points = dataset.groundtruth_points()
    reference = "dataset ground truth"
    if points is None:
        ref = sensor_depth_reference(dataset)
        points, reference = (ref.points, ref.description) if ref is not None else (None, None)
    plain = DepthAccumulator()
    for rec, f in kfs:
        plain.add(rec.depth, f.gt_depth)
    out = {"data": f"{overrides} (replay of {run_dir.name})", "keyframes": len(kfs), "reference": reference,
           "per_keyframe": {k: plain.result()[k] for k in ("abs_diff", "abs_rel", "valid_pred_fraction")},
           "variants": {}}
    for name, (kind, options) in REPLAY_VARIANTS.items():
        fuser = (TorchTSDFFuser(replace(TorchTSDFConfig(), **options)) if kind == "torch_tsdf"
                 else Open3DFuser(replace(Open3DFuserConfig(), **options)))
        t0 = time.perf_counter()
        for rec, f in kfs:
            fuser.integrate(rec.depth, f.image, rec.camera, rec.world_T_cam)
        fuse_ms = (time.perf_counter() - t0) * 1e3 / max(1, len(kfs))
        fused, masked = DepthAccumulator(), DepthAccumulator()
        for rec, f in kfs:
            depth = fuser.render_depth(rec.camera, rec.world_T_cam)
            fused.add(depth, f.gt_depth)
            masked.add(np.where(rec.depth > 0, depth, 0.0).astype(np.float32), f.gt_depth)
        res, res_masked = fused.result(), masked.result()
        row = {"abs_diff": res["abs_diff"], "abs_rel": res["abs_rel"], "valid_pred_fraction": res["valid_pred_fraction"],
               "abs_diff_on_mvs_pixels": res_masked["abs_diff"], "fusion_ms_per_keyframe": round(fuse_ms, 1),
               "skipped": getattr(fuser, "skipped", {})}
        mesh = fuser.extract_mesh()
        if points is not None and len(mesh.triangles):
            row["mesh"] = evaluate_mesh(mesh, points, n_samples=200_000, threshold=0.05,
                                        cameras=[f.camera for _, f in kfs],
                                        world_T_cams=np.stack([f.gt_world_T_cam for _, f in kfs]),
                                        depth_maps=[f.gt_depth for _, f in kfs])
        out["variants"][name] = row
        log.info("replay %s %s: %s", run_dir.name, name, {k: v for k, v in row.items() if k != "mesh"})
    return out


# --- output ------------------------------------------------------------------------------
def machine() -> dict:
    model = ""
    try:
        model = next(ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                     if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpus": os.cpu_count(), "cpu": model, "platform": platform.platform(),
            "python": platform.python_version(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "cuda": torch.cuda.is_available(),
            "load_average_1min_at_end": round(os.getloadavg()[0], 2)}


def markdown(r: dict) -> str:
    m = r["machine"]
    lines = ["# Fusion: torch_tsdf and open3d", "",
             f"Command: `{r['command']}`  ", f"Date: {r['date']}, commit {r['commit']}  ",
             f"Machine: {m['cpus']} CPUs ({m['cpu']}), {m['platform']}, torch {m['torch']} "
             f"({m['torch_threads']} threads), CUDA: {m['cuda']}; 1-minute load average at the end: "
             f"{m['load_average_1min_at_end']} (the machine is shared: other jobs slow every number).", ""]
    if "speed" in r:
        lines += ["## Integration speed (same depth maps, interleaved), 0.02 m voxels", "",
                  "| data | size | frames | open3d ms/frame | torch_tsdf ms/frame | ratio | open3d mesh ms | "
                  "torch_tsdf mesh ms (full) | triangles o3d / torch |", "|---|---|---|---|---|---|---|---|---|"]
        for s in r["speed"]:
            lines.append(f"| {s['data']} | {s['size']} | {s['frames']} | {s['open3d_integrate_ms']} | "
                         f"{s['torch_tsdf_integrate_ms']} | {s['ratio']} | {s['open3d_mesh_ms']} | "
                         f"{s['torch_tsdf_mesh_ms']} | {s['open3d_triangles']} / {s['torch_tsdf_triangles']} |")
        lines.append("")
    if "long" in r:
        lg = r["long"]
        lines += [f"## Long sequence: {lg['seconds'] / 60:g} minutes, {lg['keyframes']} keyframes (256x192), "
                  f"a mesh every 5", "",
                  f"- torch_tsdf incremental extraction, exact: median {lg['incremental_ms']['median']} ms, "
                  f"p95 {lg['incremental_ms']['p95']} ms, max {lg['incremental_ms']['max']} ms, median over the "
                  f"last quarter {lg['incremental_ms']['median_last_quarter']} ms "
                  f"({lg['incremental_ms']['median_blocks_remeshed']} blocks re-meshed per call, of {lg['blocks']})",
                  f"- torch_tsdf incremental extraction, mesh_tolerance={lg['mesh_tolerance_m']} m: median "
                  f"{lg['incremental_tol_ms']['median']} ms, p95 {lg['incremental_tol_ms']['p95']} ms, max "
                  f"{lg['incremental_tol_ms']['max']} ms, last quarter {lg['incremental_tol_ms']['median_last_quarter']} ms "
                  f"({lg['incremental_tol_ms']['median_blocks_remeshed']} blocks per call); its final mesh against an "
                  f"exact one: F-score {lg['tolerant_vs_exact_1cm']['fscore']:.4f} at 1 cm, median distance "
                  f"{lg['tolerant_vs_exact_1cm']['median_m'] * 1000:.2f} mm",
                  "- full re-mesh (torch_tsdf) at keyframe: " + ", ".join(f"{kf}: {ms} ms" for ms, kf in lg["full_remesh_ms"]),
                  "- Open3D extraction (always full) at keyframe: " + ", ".join(f"{kf}: {ms} ms" for ms, kf in lg["open3d_extract_ms"]),
                  f"- integration median: open3d {lg['integrate_ms_median']['open3d']} ms, torch_tsdf "
                  f"{lg['integrate_ms_median']['torch_tsdf']} ms (256x192 depth)",
                  f"- memory: torch_tsdf map {lg['torch_tsdf_map_mb']} MB ({lg['blocks']} blocks; voxels alone "
                  f"{lg['torch_tsdf_voxel_mb']} MB), Open3D {lg['open3d_blocks']} blocks (voxels {lg['open3d_voxel_mb']} MB), "
                  f"process peak RSS {lg['process_peak_rss_mb']} MB", ""]
    if "agreement" in r:
        a = r["agreement"]
        lines += [f"## Agreement ({a['frames']} frames of the synthetic default's ground-truth depth, 0.02 m voxels)", "",
                  f"- torch_tsdf vs open3d at 1 cm: F-score {a['torch_vs_open3d_1cm']['fscore']:.4f} "
                  f"(P {a['torch_vs_open3d_1cm']['precision']:.4f}, R {a['torch_vs_open3d_1cm']['recall']:.4f})",
                  f"- torch_tsdf vs the true surface at 5 cm: F-score {a['torch_tsdf_vs_gt_5cm']['fscore']:.4f}",
                  f"- open3d vs the true surface at 5 cm: F-score {a['open3d_vs_gt_5cm']['fscore']:.4f}", ""]
    for f in r.get("fused", []) + r.get("replay", []):
        pk = f["per_keyframe"]
        lines += [f"## Fused vs per-keyframe depth: {f['data']} ({f['keyframes']} keyframes, plane-sweep MVS)", "",
                  f"Mesh reference: {f['reference']}", "",
                  "| depth | AbsDiff (m) | AbsRel | valid fraction | fusion ms/kf | mesh acc (m) | mesh F@5cm |",
                  "|---|---|---|---|---|---|---|",
                  f"| per-keyframe MVS | {pk['abs_diff']:.4f} | {pk['abs_rel']:.4f} | {pk['valid_pred_fraction']:.3f} | - | - | - |"]
        for name, v in f["variants"].items():
            mesh = v.get("mesh")
            lines.append(f"| fused: {name} | {v['abs_diff']:.4f} | {v['abs_rel']:.4f} | {v['valid_pred_fraction']:.3f} | "
                         f"{v['fusion_ms_per_keyframe']} | "
                         + (f"{mesh['accuracy_m']:.3f} | {mesh['fscore']:.3f} |" if mesh else "- | - |"))
        if any("abs_diff_on_mvs_pixels" in v for v in f["variants"].values()):
            lines += ["", "AbsDiff on the pixels the MVS depth covers (like for like): " + ", ".join(
                f"{name} {v['abs_diff_on_mvs_pixels']:.4f}" for name, v in f["variants"].items()), ""]
        lines.append("")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    p.add_argument("--quick", action="store_true", help="small sizes (a 1-minute long sequence, fewer frames)")
    p.add_argument("--sections", default="speed,long,agreement,fused")
    p.add_argument("--replay", nargs="*", type=Path, default=[],
                   help="finished run folders whose keyframes/depth is fused again by every variant")
    p.add_argument("--name", default=None, help="output file stem (default fusion, or fusion_quick)")
    p.add_argument("--combine", nargs="+", type=Path, default=None,
                   help="merge the sections of earlier result JSONs into one fusion.json / fusion.md")
    a = p.parse_args(argv)
    if a.combine:
        merged: dict = {}
        for path in a.combine:
            part = json.loads(path.read_text())
            earlier = {k: merged.get(k, "") for k in ("command", "commit", "date")}
            merged.update(part)
            for k, v in earlier.items():
                if v and v != part[k]:
                    merged[k] = f"{v}; {part[k]}"
        name = a.name or "fusion"
        (a.out / f"{name}.json").write_text(json.dumps(merged, indent=2, default=float) + "\n")
        (a.out / f"{name}.md").write_text(markdown(merged))
        print(markdown(merged))
        return 0
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    for noisy in ("smapkit.datasets", "smapkit.core.progress", "smapkit.world"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    sections = set(a.sections.split(","))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    r: dict = {"benchmark": "fusion", "command": "python benchmarks/fusion.py " + " ".join(argv or sys.argv[1:]),
               "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               "commit": commit}
    if sections & {"speed", "agreement"}:
        synth, synth_ds = synthetic_frames(stride=10 if a.quick else 5)
    if "speed" in sections:
        r["speed"] = bench_speed(synth[:12 if a.quick else 40], "synthetic GT depth")
        holo, _ = hololens_frames(stride=4 if a.quick else 2)
        if holo:
            r["speed"] += bench_speed(holo[:12 if a.quick else 40], "HoloLens sensor depth")
    if "long" in sections:
        r["long"] = bench_long(60.0 if a.quick else 600.0, full_every=4 if a.quick else 24)
    if "agreement" in sections:
        r["agreement"] = bench_agreement(synth, synth_ds)
    if "fused" in sections:
        from smapkit.evaluation.reference import sensor_depth_reference

        def synthetic_points(ds):
            return ds.groundtruth_points(), "dataset ground truth"

        def hololens_points(ds):
            ref = sensor_depth_reference(ds)
            return (ref.points, ref.description) if ref is not None else (None, None)

        # the poses and depth fusion.md was made with
        extra = ["tracker=groundtruth", "mvs=planesweep"] + (["dataset.max_frames=100"] if a.quick else [])
        r["fused"] = [bench_fused("synthetic default", extra, synthetic_points)]
        if HOLOLENS.is_dir():
            r["fused"].append(bench_fused("HoloLens office (real)",
                                          ["dataset=folder", f"dataset.path={HOLOLENS}"] + extra, hololens_points))
    if a.replay:
        r["replay"] = [bench_replay(run_dir) for run_dir in a.replay]
    r["machine"] = machine()
    a.out.mkdir(parents=True, exist_ok=True)
    name = a.name or ("fusion_quick" if a.quick else "fusion")
    (a.out / f"{name}.json").write_text(json.dumps(r, indent=2, default=float) + "\n")
    (a.out / f"{name}.md").write_text(markdown(r))
    print(markdown(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
