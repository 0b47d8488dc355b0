"""Camera images: reading 8-bit images as gray or RGB, their size, and undistortion."""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import cv2
import numpy as np

from smapkit.core.errors import DataError
from smapkit.core.types import PinholeCamera


def read_image(path: Path) -> Optional[np.ndarray]:
    """An 8-bit image as HxW gray or HxWx3 RGB; None when missing or unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.dtype != np.uint8:
        raise DataError(path, f"expected an 8-bit image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    elif image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return np.ascontiguousarray(image)


def image_size(paths: Sequence[Path]) -> tuple[int, int]:
    """(height, width) of the first readable image among the first 20 of ``paths``."""
    for path in paths[:20]:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is not None:
            return int(image.shape[0]), int(image.shape[1])
    raise DataError(paths[0] if paths else "<no images>", "none of the first images can be read")


class Undistorter:
    """Radial-tangential (or equidistant) undistortion to the same K, maps built once.

    Keeping K means the undistorted image shows the raw image's central part; for barrel
    distortion (EuRoC: k1 = -0.28) every output pixel maps inside the raw image, so no black
    borders appear.
    """

    def __init__(self, camera: PinholeCamera, model: str = "radial-tangential") -> None:
        size = (camera.width, camera.height)
        d = np.array(camera.distortion, np.float64)
        if model == "equidistant":
            self.map_x, self.map_y = cv2.fisheye.initUndistortRectifyMap(
                camera.K, d[:4], np.eye(3), camera.K, size, cv2.CV_32FC1)
        else:
            self.map_x, self.map_y = cv2.initUndistortRectifyMap(camera.K, d, None, camera.K, size,
                                                                 cv2.CV_32FC1)
        self.camera = camera.undistorted()

    def image(self, image: np.ndarray) -> np.ndarray:
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """Nearest-neighbour remap, so no depth is blended across edges."""
        return cv2.remap(depth, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
