"""smapkit: real-time visual-inertial dense mapping with swappable components."""
__version__ = "0.1.0"
