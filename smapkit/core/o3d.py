"""Import Open3D on machines that lack the system ``libusb-1.0.so.0``.

Open3D's wheel links against libusb; the ``libusb-package`` wheel ships that library, and
loading it globally first lets ``import open3d`` resolve the symbol.
"""
from __future__ import annotations

import ctypes
import functools


@functools.lru_cache(maxsize=None)
def open3d():
    """Return the imported ``open3d`` module."""
    try:
        return __import__("open3d")
    except (OSError, ImportError):
        import libusb_package

        ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
        return __import__("open3d")
