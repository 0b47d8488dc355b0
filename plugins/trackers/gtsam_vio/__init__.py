"""GTSAM trackers: ``tracker=gtsam_vio`` (visual-inertial) and ``tracker=gtsam_vo`` (monocular).

See :mod:`smapkit_plugins.trackers.gtsam_vio.tracker`. Importing this package is light (GTSAM and
the backend load when a tracker starts).
"""
from smapkit_plugins.trackers.gtsam_vio.config import GtsamVioConfig, GtsamVoConfig
from smapkit_plugins.trackers.gtsam_vio.tracker import VIO_SPEC, VO_SPEC

__all__ = ["VIO_SPEC", "VO_SPEC", "GtsamVioConfig", "GtsamVoConfig"]
