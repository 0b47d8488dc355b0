"""Reading and writing smapkit's files: atomic writes (:mod:`smapkit.io.atomic`), trajectories
(:mod:`~smapkit.io.trajectory`), depth PNGs and keyframe folders (:mod:`~smapkit.io.depth`),
PLY meshes and points (:mod:`~smapkit.io.ply`) and ``metrics.json`` (:mod:`~smapkit.io.metrics`).
"""
from smapkit.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text, remove_stale_temps, temp_path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "remove_stale_temps", "temp_path"]
