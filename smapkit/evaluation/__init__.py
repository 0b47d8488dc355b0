"""Evaluation protocols of the paper: depth, mesh and trajectory metrics, run-output I/O.

``score_run(trajectory, keyframes, mesh, GroundTruth(...))`` gives the ``metrics.json``
groups; ``python -m smapkit.evaluate`` is its command line.
"""
from smapkit.evaluation.score import GroundTruth, score_run

__all__ = ["GroundTruth", "score_run"]
