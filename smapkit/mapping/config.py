"""The run configuration schema and the override handling shared by the CLI and tests.

Stage groups (``dataset``, ``tracker``, ``keyframes``, ``completer``, ``mvs``, ``fuser``)
hold the config dataclass of one installed plugin each. The primary config
(``conf/smapkit.yaml``) picks the embedded defaults.

Hydra refuses ``+group=x`` for a group that the defaults list already names, so smapkit
treats ``+group=x`` and ``group=x`` alike for its stage groups: :func:`normalise_overrides`
drops the ``+`` before Hydra parses the command line. ``python -m smapkit +tracker=gtsam_vio``
and ``python -m smapkit tracker=gtsam_vio`` are the same run.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from omegaconf import MISSING, OmegaConf

from smapkit.core.errors import SmapkitError
from smapkit.core.progress import ProgressOptions
from smapkit.core.registry import GROUPS, Registry
from smapkit.mapping.viewer import ViewerOptions


def _find_conf_dir() -> Path:
    """The installed config folder: the package ``smapkit_conf`` (the repository's ``conf/``,
    shipped in the wheel and mapped there by editable installs); the source tree's ``conf/``
    when smapkit runs uninstalled."""
    from importlib.resources import files

    try:
        return Path(str(files("smapkit_conf")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[1] / "conf"


CONF_DIR = _find_conf_dir()
PRIMARY_CONFIG = "smapkit"
JOB_DIRNAME_BYTES = 120


def job_dirname(override_dirname: str, limit: int = JOB_DIRNAME_BYTES) -> str:
    """A sweep job's folder name from Hydra's ``override_dirname``: one folder, with each ``/``
    of a value (``data.train=/root/data/train``) written ``_`` so that it nests no folders; as it
    is up to ``limit`` bytes, else its first bytes and a hash of the whole (a long override list
    once made the name pass the file system's 255 bytes: ``OSError: File name too long``)."""
    raw = override_dirname.encode()
    name = override_dirname.replace("/", "_")
    if len(raw) <= limit:
        return name
    digest = hashlib.sha1(raw).hexdigest()[:10]
    return name.encode()[:limit - 11].decode("utf-8", "ignore") + "-" + digest


# ``${smapkit_dirname:...}`` in conf/smapkit.yaml and conf/train.yaml (sweep subdir); registered
# on import, so a launcher's worker process that imports smapkit has it too
OmegaConf.register_new_resolver("smapkit_dirname", job_dirname, replace=True)


@dataclass
class ThreadOptions:
    """CPU threads of the libraries' own pools, set once at the start of a run, process-wide
    (:func:`smapkit.core.devices.set_thread_budget`; ``metrics.json`` ``threads`` gives the
    effective counts). None leaves the library's default (torch: ``OMP_NUM_THREADS`` or the
    cores; OpenCV and Open3D: the cores). GTSAM runs on the calling thread.

    The defaults (1 each) were measured on 2 cores (benchmarks/results/depth_workers.md): the run's
    own three threads (tracking, depth, fusion) already fill them, the libraries' defaults
    (2 / 2 / 2) were the slowest setting there, and one torch thread keeps the default run's
    depth independent of the machine's core count. On a machine with more cores, give the
    networks more: ``pipeline.threads.torch=N``."""

    torch: Optional[int] = 1       # torch.set_num_threads: intra-op threads of the networks
    opencv: Optional[int] = 1      # cv2.setNumThreads: OpenCV's pool (image work, gtsam_vio's frontend)
    open3d: Optional[int] = 1      # open3d.utility.set_max_threads: Open3D's TBB pool (fuser=open3d)


@dataclass
class PipelineOptions:
    """How the stages run."""

    parallel: bool = True          # tracking, MVS and fusion in their own threads
    queue_size: int = 1            # bound of each inter-stage queue (tracking waits when full); 1 against 4,
                                   # full default runs on the tuning sequences 1e / 1m / 2e / 2m: latency p95
                                   # 1.90 against 2.75 s, mesh F 0.753 / 0.754, real-time factor 0.61 / 0.61
                                   # (benchmarks/results/vio_mapping_queue.md); +experiment=live keeps 4
    depth_workers: int = 2         # depth-stage threads side by side (parallel mode; plugins must declare concurrent);
                                   # 2 on 2 cores: 1.6x real time against 1 (benchmarks/results/depth_workers.md)
    sparse_max_depth: float = 5.0  # landmarks deeper than this (m) are dropped from sparse depth
    sparse_max_reproj_error: float = 2.0  # landmarks with larger reprojection error (px) dropped
    mesh_every: int = 5            # extract the mesh every N fusions for observers (0: only at the end)
    mesh_every_s: float = 0.0      # also every S seconds while the map changes, for observers (0: off)
    mesh_in_background: bool = True  # observers' meshes from a low-priority thread (fusers with live_mesh)
    mesh_nice: int = 10            # niceness added to that thread (Linux; 0: as the other threads)
    max_frames: Optional[int] = None  # stop after this many frames
    on_stage_error: str = "skip"   # skip: log and skip a failing keyframe/frame; raise: stop the run
    max_consecutive_failures: int = 10  # failures in a row of one stage that stop the run (0: never)
    backlog: str = "wait"          # depth queue full: wait (tracking waits) or drop_oldest (live use)
    tracker_process: str = "auto"  # the tracker in a process of its own: auto (when it declares own_process:
                                   # gtsam_vio, gtsam_vo), true, false (smapkit/mapping/tracker_process.py)
    playback_rate: float = 0.0     # 0: read frames as fast as tracking goes; R > 0: at R x the camera's
                                   # rate, as a live camera gives them (1.0; +experiment=live)
    read_ahead: int = 2            # frames read in a thread of their own ahead of tracking (smapkit/mapping/read_ahead.py;
                                   # 0: read inline)
    final_trajectory: bool = False  # trajectory.txt's rows between the first and the last keyframe moved with the
                                   # keyframes' corrections in the map since they were tracked (mapping/final_poses.py;
                                   # gtsam_vio tuning sequences: ATE 2.35 -> 1.52 cm, mesh F 0.754 -> 0.750 through
                                   # the mesh's alignment, which follows the trajectory: off by default)
    refuse_moved: bool = False     # at the end, fuse every keyframe again at its final pose (depth scaled by its
                                   # window's scale change) when any moved since it was predicted or fused (mapping/final_poses.py)
    refuse_min_move_m: float = 0.005  # ... a move of this much (or 0.2 degrees) counts
    refuse_scale_depth: bool = True  # ... each depth times its window's scale change (false: as predicted)
    grace_s: float = 20.0          # after SIGINT/SIGTERM/SIGHUP, seconds to map the queued keyframes
    checkpoint_every: int = 0      # checkpoint map and trajectory every N fused keyframes (0: off)
    threads: ThreadOptions = field(default_factory=ThreadOptions)  # thread pools per library
    keep_freed_memory: bool = True  # glibc keeps freed blocks up to 32 MiB for the next tensor instead of unmapping them
                                   # (smapkit/core/memory.py; benchmarks/results/allocator.md); metrics.json
                                   # keep_freed_memory says whether it applied


@dataclass
class EvaluationOptions:
    """How ``metrics.json`` is scored against the dataset's ground truth."""

    enabled: bool = True
    depth_max: Optional[float] = None   # cap GT depth (m); the EuRoC protocol uses 3.0
    mesh_samples: int = 200_000         # points sampled on the predicted mesh (paper: 800K)
    mesh_threshold: float = 0.05        # precision / recall distance (m)
    trajectory_align: str = "se3"       # se3 for metric systems, sim3 for monocular ones
    reference_mesh: bool = True         # no GT mesh but sensor depth: score against its 1 cm fusion
    reference_fuser: str = "torch_tsdf"  # the fuser plugin that fuses that reference


@dataclass
class SmapkitConfig:
    """The whole run: one plugin config per stage group, plus run options."""

    dataset: Any = MISSING
    tracker: Any = MISSING
    keyframes: Any = MISSING
    completer: Any = MISSING
    mvs: Any = MISSING
    fuser: Any = MISSING
    pipeline: PipelineOptions = field(default_factory=PipelineOptions)
    evaluation: EvaluationOptions = field(default_factory=EvaluationOptions)
    viewer: ViewerOptions = field(default_factory=ViewerOptions)        # viewer=rerun: live view
    progress: ProgressOptions = field(default_factory=ProgressOptions)  # bar / log lines
    seed: int = 0
    resume: Optional[str] = None   # +resume=RUN_DIR: continue from RUN_DIR's last checkpoint


_GROUP_OVERRIDE = re.compile(r"^\+{1,2}(?P<group>%s)=" % "|".join((*GROUPS, "resume")))


def normalise_overrides(overrides: list[str]) -> list[str]:
    """Drop the ``+`` / ``++`` of stage-group choices (``+mvs=spa`` -> ``mvs=spa``)."""
    return [_GROUP_OVERRIDE.sub(lambda m: m.group("group") + "=", o) for o in overrides]


def available_choices(group: str, registry: Registry, search_dirs: list[Path] = ()) -> list[str]:
    """Plugin names plus the YAML presets in ``conf/<group>/`` and in the user's
    ``hydra.searchpath`` folders (``search_dirs``)."""
    names = set(registry.specs(group))
    for folder in (CONF_DIR, *search_dirs):
        if (folder / group).is_dir():
            names.update(p.stem for p in (folder / group).glob("*.yaml"))
    return sorted(names)


def search_dirs(overrides: list[str]) -> list[Path]:
    """The folders of a ``hydra.searchpath=[file://DIR, pkg://package]`` override."""
    from importlib.resources import files

    dirs = []
    for text in overrides:
        key, _, value = text.lstrip("+").partition("=")
        if key != "hydra.searchpath":
            continue
        for item in value.strip("[]").split(","):
            item = item.strip().strip("'\"")
            if item.startswith("file://"):
                dirs.append(Path(item[len("file://"):]).expanduser())
            elif item.startswith("pkg://"):
                try:
                    dirs.append(Path(str(files(item[len("pkg://"):].replace("/", ".")))))
                except (ModuleNotFoundError, TypeError):
                    pass  # Hydra reports it
    return dirs


def validate_overrides(overrides: list[str], registry: Registry) -> None:
    """Raise SmapkitError (one line) for a malformed override or an unknown stage choice."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import ChoiceSweep
    from hydra.errors import HydraException

    parser = OverridesParser.create()
    user_dirs = search_dirs(overrides)
    for text in overrides:
        try:
            override = parser.parse_override(text)
        except HydraException as exc:
            first = str(exc).strip().splitlines()[0]
            raise SmapkitError(f"malformed override '{text}': {first} "
                               f"(write key=value, e.g. mvs=planesweep or pipeline.parallel=false)") from None
        group = override.key_or_group
        if group not in GROUPS or override.is_delete():
            continue
        value = override.value()
        values = value.list if isinstance(value, ChoiceSweep) else [value]
        choices = available_choices(group, registry, user_dirs)
        for v in values:
            if isinstance(v, str) and v not in choices:
                raise SmapkitError(f"unknown {group} '{v}'; available: {', '.join(choices)}")


def check_composes(overrides: list[str]) -> None:
    """Compose once with the non-sweep, non-Hydra overrides; a bad key or value becomes one
    SmapkitError line (Hydra would print a multi-line report)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    plain = [o for o in overrides if (not o.lstrip("+~").startswith("hydra")
                                      or o.lstrip("+~").startswith("hydra.searchpath="))  # user config folders
             and not parser.parse_override(o).is_sweep_override()]
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
            compose(config_name=PRIMARY_CONFIG, overrides=plain)
    except Exception as exc:  # Hydra and OmegaConf errors: their first lines, in one
        parts = []
        while exc is not None:
            first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
            if first and first not in parts:
                parts.append(first.rstrip("."))
            exc = exc.__cause__
        raise SmapkitError(": ".join(parts) or "the overrides do not compose") from None


_LAST_REGISTERED: list = []   # the registry whose configs the ConfigStore holds now


def register_schema(registry: Registry) -> None:
    """Put the run schema and every plugin config into Hydra's ConfigStore (once per registry
    in a row: storing them is about a third of a composition)."""
    from hydra.core.config_store import ConfigStore

    if _LAST_REGISTERED and _LAST_REGISTERED[0] is registry:
        return
    ConfigStore.instance().store(name="smapkit_schema", node=SmapkitConfig)
    registry.register_configs()
    _LAST_REGISTERED[:] = [registry]


def compose_config(overrides: list[str] = (), registry: Registry | None = None):
    """Compose the run config outside the CLI (tests, notebooks), with the CLI's rules."""
    from hydra import compose, initialize_config_dir

    from smapkit.core.registry import default_registry

    registry = registry or default_registry()
    overrides = normalise_overrides(list(overrides))
    validate_overrides(overrides, registry)
    register_schema(registry)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        return compose(config_name=PRIMARY_CONFIG, overrides=overrides)
