"""The optional capabilities the framework reads from plugins, declared in one place.

The contract is docs/architecture.md ("Optional capabilities"). Two kinds:

- Declared attributes, with their defaults, on the stage interfaces of
  :mod:`smapkit.core.interfaces`: ``Tracker.reads_ground_truth``, ``scale_observable``,
  ``trajectory_align``, ``claims_accuracy``; ``KeyframeSelector.history``;
  ``DepthCompleter.gives_prior``, ``provides_decoder_features``, ``concurrent``;
  ``MVSNet.claims_accuracy``, ``requires_decoder_features``, ``concurrent``. A plugin overrides
  them as class (or instance) attributes;
  the core reads them with :func:`declared`, which takes the default from the interface's
  declaration (so a plugin that does not subclass its interface gets the same default).
- Optional methods, as the runtime-checkable protocols below, which the core tests with
  ``isinstance``: :class:`StageTiming`, :class:`PluginStats`, :class:`FlushingTracker`
  (trackers), :class:`SavableFuser`, :class:`ResettableFuser`, :class:`LiveMeshing` (fusers), :class:`AdaptableMVS` (MVS),
  :class:`PreparingStage` (completers, MVS).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from smapkit.core.interfaces import Tracker
from smapkit.core.types import without_ground_truth

if TYPE_CHECKING:
    from smapkit.core.interfaces import DepthCompleter
    from smapkit.core.types import KeyframeWindow, Mesh


@runtime_checkable
class StageTiming(Protocol):
    """A tracker timing its own stages: mean ms per call (``frontend``, ``backend``, ...),
    merged into ``metrics.json``'s ``timing_ms`` without overwriting the pipeline's keys."""

    def stage_timing_ms(self) -> dict[str, float]: ...


@runtime_checkable
class PluginStats(Protocol):
    """A tracker or keyframe selector reporting its counts, written to ``metrics.json`` under
    ``"tracker"`` or ``"keyframe_selection"``."""

    def stats(self) -> dict: ...


@runtime_checkable
class FlushingTracker(Protocol):
    """A tracker that holds results back (``gtsam_vio`` keeps its first keyframes out of the map
    until its history refinement): after the last frame of a run that was not stopped by an
    error, ``flush()`` returns the results of earlier frames posed only now, oldest first, with
    their keyframes; the pipeline applies and maps them as it does ``TrackingResult.recovered``
    (within ``recovers_frames``)."""

    def flush(self) -> tuple: ...


@runtime_checkable
class RigCheckingTracker(Protocol):
    """A tracker that can tell before the run whether it works on a rig (``gtsam_vio`` needs an
    IMU): ``rig_problem(rig)`` returns the one-line reason it cannot, or None. The runner asks
    right after building the dataset and the tracker, before the networks load, and stops with
    that line."""

    def rig_problem(self, rig) -> str | None: ...


@runtime_checkable
class PreparingStage(Protocol):
    """A completer or MVS that does one-off work for the rig's camera before the first frame
    (``completer=spa``, ``mvs=spa``: trace their networks at its working size). The runner
    calls ``prepare(camera)`` once after building the stages, outside the timed run, and writes
    the milliseconds it took to ``metrics.json``'s ``timing_ms["prepare"]``."""

    def prepare(self, camera) -> None: ...


@runtime_checkable
class SavableFuser(Protocol):
    """A fuser whose whole map can be written and read back: checkpoints hold it in
    ``checkpoint/map/`` and ``+resume`` loads it. ``save`` writes into an existing, empty
    folder; ``load`` replaces the fuser's map with the one saved there. A fuser with only one
    of the two is not savable (checkpoints keep the depth maps, and a resumed run fuses them
    again)."""

    def save(self, folder: Path) -> Any: ...

    def load(self, folder: Path) -> None: ...


@runtime_checkable
class ResettableFuser(Protocol):
    """A fuser that can empty its map, keeping its settings: ``pipeline.refuse_moved`` then
    fuses every keyframe again at its final pose (:mod:`smapkit.mapping.final_poses`)."""

    def reset(self) -> None: ...


@runtime_checkable
class LiveMeshing(Protocol):
    """A fuser that meshes for observers beside the thread that integrates: ``live_mesh()``
    may be called from another thread while ``integrate`` runs, holds integration back only
    while it copies what changed since its last call (not while it meshes, which must not
    hold Python's GIL for long), and returns the whole current surface, or None when nothing
    was fused since its last call. The pipeline then extracts the observers' meshes in its
    ``smapkit-mesher`` thread (:mod:`smapkit.mapping.mesher`); a fuser without it has them
    extracted by the fusion thread. The run's final mesh is still ``extract_mesh()``
    (``fuser=torch_tsdf``, ``fuser=open3d``)."""

    def live_mesh(self) -> Mesh | None: ...


@runtime_checkable
class AdaptableMVS(Protocol):
    """An MVS that fine-tunes itself (and ``completer``) on a recording's windows without
    ground truth, for ``python -m smapkit.adapt``: writes the weights to ``out_path`` and
    returns the losses before and after (``mvs=spa``)."""

    def adapt(self, windows: list[KeyframeWindow], completer: DepthCompleter, options: dict[str, str],
              out_path: Path) -> dict: ...


def declared(stage: Any, interface: type, name: str) -> Any:
    """The value ``stage`` declares for the capability attribute ``name`` of ``interface``,
    else the default that ``interface`` declares. AttributeError for a name ``interface``
    does not declare (a misspelt capability fails loudly instead of reading a default)."""
    default = getattr(interface, name)
    return getattr(stage, name, default)


def handed_to(tracker: Any, frame):
    """``frame`` as a tracker gets it: with its ground truth only when the tracker declares
    ``reads_ground_truth`` (an oracle), else without (:func:`without_ground_truth`)."""
    return frame if declared(tracker, Tracker, "reads_ground_truth") else without_ground_truth(frame)
