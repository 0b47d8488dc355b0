"""Opt-in checkpoints of a long run (``pipeline.checkpoint_every=N``) and ``+resume=RUN_DIR``.

Every N fused keyframes the fusion thread replaces ``RUN_DIR/checkpoint/`` (written as
``checkpoint.tmp/`` and renamed, so a kill leaves the previous checkpoint whole)::

    state.json      format, config fingerprint, frames tracked, timestamps of the fused keyframes
    trajectory.txt  TUM rows of the frames tracked so far
    map/            the fuser's map, when the fuser is savable (``save`` and ``load``)

The depth maps of the fused keyframes are the run's own ``keyframes/`` (each written
atomically as it is fused).

Resuming reads the dataset again from its first frame: the tracker runs over every frame,
which rebuilds its state and the keyframe map (tracking is the cheap part of a run), but
the keyframes fused before the checkpoint are not mapped again. Their depth is read from
``RUN_DIR/keyframes/`` (millimetre PNGs) and the fuser loads the saved map; a fuser without
``load`` fuses those depth maps again instead. The resumed run writes a complete new run
directory. The trajectory of the checkpoint is compared with the replayed one: a tracker
that does not give the same poses again is reported, since the map was built with the old ones.

The optional fuser capability read here is :class:`~smapkit.core.capabilities.SavableFuser`:
``save(folder)`` writes the whole map into the (existing, empty) ``folder``, ``load(folder)``
replaces the fuser's map with the one saved there. A fuser without both is not savable.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from smapkit.core.capabilities import SavableFuser
from smapkit.core.errors import DataError, SmapkitError
from smapkit.core.types import DepthPrediction
from smapkit.mapping.results import RunResult

log = logging.getLogger(__name__)

FORMAT = 1
FOLDER = "checkpoint"
# config keys that may change between a run and its resumption
_FREE_KEYS = {"resume", "evaluation"}
_FREE_PIPELINE_KEYS = {"checkpoint_every", "max_frames", "grace_s", "backlog", "on_stage_error",
                       "max_consecutive_failures", "mesh_every", "mesh_every_s", "mesh_in_background",
                       "mesh_nice", "parallel", "queue_size", "threads", "depth_workers", "read_ahead"}


def fingerprint(cfg: DictConfig) -> dict:
    """The parts of the config that decide what a run maps (stages, dataset, seed, filters)."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    plain = {k: v for k, v in plain.items() if k not in _FREE_KEYS and k != "hydra"}
    plain["pipeline"] = {k: v for k, v in plain.get("pipeline", {}).items() if k not in _FREE_PIPELINE_KEYS}
    return json.loads(json.dumps(plain, default=str))


class Checkpointer:
    """Writes ``output_dir/checkpoint/`` from the fusion thread (the pipeline's ``on_checkpoint``)."""

    def __init__(self, cfg: DictConfig, output_dir: Path, fuser, fuser_name: str) -> None:
        self.output_dir = Path(output_dir)
        self.fingerprint = fingerprint(cfg)
        self.fuser, self.fuser_name = fuser, fuser_name
        self.count = 0
        if not isinstance(fuser, SavableFuser):
            log.warning("fuser=%s has no save(folder) and load(folder): checkpoints keep the trajectory "
                        "and the keyframe depth maps, and a resumed run fuses those depth maps again",
                        fuser_name)

    def __call__(self, result: RunResult) -> None:
        from smapkit.io.metrics import write_metrics_json
        from smapkit.io.trajectory import write_tum_trajectory

        n = len(result.timestamps_ns)  # the tracking thread appends; take a consistent prefix
        ts, poses = list(result.timestamps_ns[:n]), list(result.world_T_cam[:n])
        fused = [m.keyframe.timestamp_ns for m in result.mapped]
        tmp = self.output_dir / f"{FOLDER}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        write_tum_trajectory(tmp / "trajectory.txt", np.asarray(ts, np.int64),
                             np.asarray(poses).reshape(-1, 4, 4))
        has_map = isinstance(self.fuser, SavableFuser)
        if has_map:
            (tmp / "map").mkdir()
            self.fuser.save(tmp / "map")
        state = {"format": FORMAT, "frames": n, "fused_keyframes_ns": fused, "map": has_map,
                 "fuser": self.fuser_name, "config": self.fingerprint}
        write_metrics_json(tmp / "state.json", state)
        final, old = self.output_dir / FOLDER, self.output_dir / f"{FOLDER}.old"
        if final.exists():
            if old.exists():
                shutil.rmtree(old)
            os.rename(final, old)
        os.rename(tmp, final)
        if old.exists():
            shutil.rmtree(old)
        self.count += 1
        log.info("checkpoint %d: %d frames, %d fused keyframes -> %s", self.count, n, len(fused), final)


class Resume:
    """What a resumed run takes from ``run_dir``: restored keyframe depths and the map."""

    def __init__(self, cfg: DictConfig, run_dir: str | Path) -> None:
        from smapkit.io.depth import read_keyframes
        from smapkit.io.metrics import read_metrics_json
        from smapkit.io.trajectory import read_tum_trajectory

        self.run_dir = Path(run_dir).expanduser()
        folder = self.run_dir / FOLDER
        if not (folder / "state.json").is_file() and (self.run_dir / f"{FOLDER}.old" / "state.json").is_file():
            folder = self.run_dir / f"{FOLDER}.old"  # killed between the two renames
        self.folder = folder
        if not (folder / "state.json").is_file():
            raise SmapkitError(f"resume={self.run_dir}: no checkpoint there ({folder / 'state.json'} is "
                               f"missing); a run writes checkpoints with pipeline.checkpoint_every=N")
        state = read_metrics_json(folder / "state.json")
        if state.get("format") != FORMAT:
            raise DataError(folder / "state.json", f"checkpoint format {state.get('format')}, expected {FORMAT}")
        now = fingerprint(cfg)
        if state["config"] != now:
            diff = sorted(_differences(state["config"], now))
            raise SmapkitError(f"resume={self.run_dir}: the checkpoint was made with another config "
                               f"(differs at {', '.join(diff[:5])}); resume with the original run's "
                               f"options")
        self.state = state
        wanted = set(int(t) for t in state["fused_keyframes_ns"])
        records = [r for r in read_keyframes(self.run_dir / "keyframes") if r.timestamp_ns in wanted]
        missing = wanted - {r.timestamp_ns for r in records}
        if missing:
            raise DataError(self.run_dir / "keyframes", f"{len(missing)} keyframe(s) of the checkpoint "
                                                        f"have no depth map (first: {min(missing)})")
        self.restored = {r.timestamp_ns: DepthPrediction(r.depth) for r in records}
        self.trajectory = read_tum_trajectory(folder / "trajectory.txt") if state["frames"] else None

    def load_map(self, fuser, fuser_name: str) -> bool:
        """Load the saved map into ``fuser``; False when there is none or the fuser cannot."""
        if not self.state.get("map"):
            return False
        if not isinstance(fuser, SavableFuser):
            log.warning("fuser=%s has no save(folder) and load(folder): fusing the %d restored depth "
                        "maps again", fuser_name, len(self.restored))
            return False
        fuser.load(self.folder / "map")
        return True

    def check_trajectory(self, result: RunResult, tol_m: float = 1e-6) -> float | None:
        """Largest position difference (m) between the checkpoint's and the replayed poses."""
        if self.trajectory is None or not result.timestamps_ns:
            return None
        ts, poses = self.trajectory
        replay = {int(t): p for t, p in zip(result.timestamps_ns, result.world_T_cam)}
        diffs = [float(np.linalg.norm(replay[int(t)][:3, 3] - p[:3, 3])) for t, p in zip(ts, poses)
                 if int(t) in replay]
        worst = max(diffs) if diffs else None
        if worst is not None and worst > tol_m:
            log.warning("resume: the tracker gave other poses than before the checkpoint (up to %.4f m); "
                        "the restored map was built with the old ones", worst)
        return worst


def _differences(a, b, prefix: str = "") -> set[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = set()
        for k in set(a) | set(b):
            out |= _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return set() if a == b else {prefix.rstrip(".")}
