"""A ray-cast box room with a red sphere, shared by the fuser tests (fuser=open3d, torch_tsdf)."""
from __future__ import annotations

import numpy as np
import pytest

from smapkit.core.geometry import invert_pose, make_pose, pinhole_rays, so3_exp
from smapkit.core.types import PinholeCamera


class BoxRoom:
    """A 4 x 3 x 4 m box room (gray) with a red sphere, ray-cast to RGB and z-depth."""

    camera = PinholeCamera(160, 120, 120.0, 120.0, 79.5, 59.5)
    red, gray = np.array([220, 30, 30]), np.array([128, 128, 128])
    sphere_centre, sphere_radius = np.array([0.3, 0.1, 1.2]), 0.4

    def __init__(self) -> None:
        from smapkit.core.o3d import open3d

        self.o3d = o3d = open3d()
        box = o3d.geometry.TriangleMesh.create_box(4.0, 3.0, 4.0)
        box.translate((-2.0, -1.5, -1.5))
        sphere = o3d.geometry.TriangleMesh.create_sphere(self.sphere_radius, 60)
        sphere.translate(self.sphere_centre)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.box_id = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
        self.sphere_id = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(sphere))

    def render(self, world_T_cam: np.ndarray, camera: PinholeCamera | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(HxWx3 uint8 RGB, HxW float32 z-depth) seen from ``world_T_cam``."""
        rays = pinhole_rays(camera or self.camera, world_T_cam)
        ans = self.scene.cast_rays(rays)
        t = ans["t_hit"].numpy()
        depth = (t * (rays.numpy()[..., 3:] @ invert_pose(world_T_cam)[2, :3])).astype(np.float32)
        depth[~np.isfinite(depth)] = 0.0
        on_sphere = ans["geometry_ids"].numpy() == self.sphere_id
        image = np.where(on_sphere[..., None], self.red, self.gray).astype(np.uint8)
        return image, depth

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) distance of (N, 3) points to the room's surfaces."""
        query = self.o3d.core.Tensor(np.ascontiguousarray(points, np.float32))
        return self.scene.compute_distance(query).numpy()

    @staticmethod
    def views() -> list[np.ndarray]:
        """Cameras near the back of the room looking forward, swinging left and right."""
        return [make_pose(so3_exp([0.0, yaw, 0.0]), [0.1 * yaw, 0.0, -0.8]) for yaw in np.linspace(-0.5, 0.5, 6)]

    @staticmethod
    def between_views() -> np.ndarray:
        """A pose between the fused views."""
        return make_pose(so3_exp([0.05, 0.2, 0.0]), [0.05, 0.1, -0.7])


@pytest.fixture(scope="session")
def box_room() -> BoxRoom:
    return BoxRoom()
