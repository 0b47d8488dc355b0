"""Ray-traced rendering of a :class:`~smapkit.world.scene.Scene` (rays cast by
:mod:`smapkit.world.raycast`: Open3D's RaycastingScene, or torch where Open3D is missing).

One primary ray per pixel (pixel centres at integer coordinates, OpenCV camera: x right,
y down, z forward), textured Lambertian shading with the scene's point lights and cast
shadows (shadow rays to every light, on a 2-pixel grid plus every pixel near a shadow or
depth edge), an ambient term for inter-reflection and emissive windows / lamp shades. Then a camera model: optics blur, optional motion blur from
the camera velocity, auto-exposure with per-frame jitter, white balance, vignetting, gamma,
clipping, an ISP tone curve and sharpening, signal-dependent sensor noise and 8-bit
quantisation.

Noise and jitter are drawn only when an ``rng`` is passed, so ``render(cam, pose)`` is
deterministic and noiseless.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smapkit.core.types import PinholeCamera
from smapkit.world.materials import GAMMA, sample_texture
from smapkit.world.scene import Scene


@dataclass(frozen=True)
class PhotometricConfig:
    """Camera model. Noise std in DN (0..255): ``sqrt(read_noise^2 + shot_noise^2 * DN)``;
    the defaults match EuRoC cam0 measured from its static frames (about 1.4 DN at mid grey).
    The ISP and optics defaults were tuned so that image statistics match real frames
    (``benchmarks/world_realism.py``)."""

    exposure_jitter: float = 0.15      # per-frame log-exposure std (auto-exposure changes)
    white_balance_jitter: float = 0.03  # per-channel log-gain std
    read_noise: float = 0.8            # DN std at black
    shot_noise: float = 0.11           # DN std per sqrt(DN) (signal-dependent part)
    vignetting: float = 0.25           # brightness loss in the image corners (0..1)
    motion_blur: bool = False          # blur along the image motion given by the velocity
    exposure_time_s: float = 0.008     # shutter time for motion blur
    target_grey: float = 0.42          # auto-exposure target: mean display brightness (0..1)
    lens_blur_px: float = 0.5          # Gaussian optics PSF sigma at render resolution (px)
    shadows: bool = True               # cast shadow rays (off: faster, flatter images)
    shadow_stride: int = 2             # shadow rays on every n-th pixel, exact ones near edges
    tone_contrast: float = 0.4         # ISP S-curve strength on display values (0 = plain gamma)
    sharpen: float = 0.8               # ISP unsharp-mask amount (sigma 1 px)


class Renderer:
    """Renders RGB and z-depth of one scene from any pinhole camera and pose."""

    def __init__(self, scene: Scene, photometric: PhotometricConfig = PhotometricConfig()):
        self.scene = scene
        self.photometric = photometric
        self._rc = scene.raycasting_scene()
        self._emission = np.array([m.emission for m in scene.materials], np.float32)
        self._emission_scale = float(np.mean(scene.light_rgb)) if len(scene.light_rgb) else 1.0
        self._tri_material16 = scene.tri_material.astype(np.int16)
        self._light_pos = scene.light_pos.astype(np.float32)
        self._light_rgb = scene.light_rgb.astype(np.float32)
        self._ambient = scene.ambient_rgb.astype(np.float32)
        self._vignette_key = None
        uvs = scene.uvs.astype(np.float32)
        self._uv0 = np.ascontiguousarray(uvs[:, 0])
        self._du1 = np.ascontiguousarray(uvs[:, 1] - uvs[:, 0])
        self._du2 = np.ascontiguousarray(uvs[:, 2] - uvs[:, 0])

    # ------------------------------------------------------------------ rays

    def _cast(self, camera: PinholeCamera, world_T_cam: np.ndarray):
        """Primary rays -> (origin (3,), dirs (H*W, 3) world with unit camera z, the hits)."""
        R = np.asarray(world_T_cam[:3, :3], np.float32)
        origin = np.asarray(world_T_cam[:3, 3], np.float32)
        dirs = cv2.transform(self._cam_dirs(camera).reshape(-1, 1, 3), R).reshape(-1, 3)
        rays = np.empty((dirs.shape[0], 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        return origin, dirs, self._rc.cast_rays(rays)

    def _cam_dirs(self, camera: PinholeCamera) -> np.ndarray:
        """(H*W, 3) float32 ray directions in the camera frame, z = 1 (cached per camera)."""
        key = (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
        if getattr(self, "_dirs_key", None) != key:
            u, v = np.meshgrid(np.arange(camera.width, dtype=np.float32), np.arange(camera.height, dtype=np.float32))
            self._dirs = np.stack([(u.ravel() - camera.cx) / camera.fx, (v.ravel() - camera.cy) / camera.fy,
                                   np.ones(u.size, np.float32)], axis=1).astype(np.float32)
            self._dirs_key = key
        return self._dirs

    def render_depth(self, camera: PinholeCamera, world_T_cam: np.ndarray) -> np.ndarray:
        """HxW float32 z-depth in metres (0 where the ray hits nothing)."""
        _, _, hits = self._cast(camera, world_T_cam)
        t = hits["t_hit"]
        depth = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
        return depth.reshape(camera.height, camera.width)

    # ------------------------------------------------------------------ shading

    def radiance(self, camera: PinholeCamera, world_T_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linear scene radiance (H, W, 3) float32 and z-depth (H, W) float32."""
        sc = self.scene
        h, w = camera.height, camera.width
        origin, d, hits = self._cast(camera, world_T_cam)
        t = hits["t_hit"]
        hit = np.isfinite(t)
        all_hit = bool(hit.all())
        if not all_hit:  # misses (camera outside the room): shade a dummy hit, zero it below
            t = np.where(hit, t, 0.0).astype(np.float32)
        tri = hits["primitive_ids"]
        tri = tri if all_hit else np.where(hit, tri, 0)
        bary = hits["primitive_uvs"]
        n = hits["primitive_normals"]
        dn = np.einsum("ij,ij->i", n, d)
        n *= np.where(dn > 0, -1.0, 1.0).astype(np.float32)[:, None]  # face the camera (two-sided)
        p = origin + d * t[:, None]
        num = t.shape[0]

        # texture lookup: per-corner uv interpolated with barycentrics, mip level from footprint
        uv = self._uv0[tri]
        uv += self._du1[tri] * bary[:, :1]
        uv += self._du2[tri] * bary[:, 1:2]
        cos_view = np.abs(dn) / np.sqrt(np.einsum("ij,ij->i", d, d))
        footprint = t / camera.fx / np.maximum(cos_view, 0.25)
        mat = self._tri_material16[tri]
        order = np.argsort(mat, kind="stable")  # radix sort on int16
        mat_sorted = mat[order]
        bounds = np.flatnonzero(np.diff(mat_sorted)) + 1
        albedo = np.empty((num, 3), np.float32)
        for s0, s1 in zip(np.r_[0, bounds], np.r_[bounds, num]):
            sel = order[s0:s1]
            albedo[sel] = sample_texture(sc.materials[mat_sorted[s0]], uv[sel], footprint[sel])

        # irradiance: ambient (slightly brighter on up-facing surfaces) + shadowed point lights
        irr = (0.85 + 0.15 * n[:, 2:3]) * self._ambient
        if len(sc.light_pos):
            o = p + n * np.float32(2e-3)
            to_l = self._light_pos[None, :, :] - o[:, None, :]                         # (N, L, 3)
            dist2 = np.einsum("ilk,ilk->il", to_l, to_l)
            cos_l = np.maximum(np.einsum("ik,ilk->il", n, to_l), 0) / np.sqrt(dist2)
            if self.photometric.shadows:
                cos_l *= self._visibility(o, t.reshape(h, w), camera)
            cos_l /= dist2 + np.float32(0.05)
            irr += _mix(cos_l, self._light_rgb)
        rad = albedo * (irr + self._emission[mat][:, None] * self._emission_scale)
        if not all_hit:
            rad[~hit] = 0
        return rad.reshape(h, w, 3), t.astype(np.float32, copy=False).reshape(h, w)

    def _occlusion_free(self, o: np.ndarray) -> np.ndarray:
        """(K, 3) surface points -> (K, L) float32: 1 where light l is visible, 0 where occluded."""
        n_l = len(self._light_pos)
        rays = np.empty((o.shape[0], n_l, 6), np.float32)
        rays[:, :, :3] = o[:, None, :]
        rays[:, :, 3:] = self._light_pos[None, :, :] - o[:, None, :]
        occ = self._rc.test_occlusions(rays.reshape(-1, 6), tnear=1e-4, tfar=0.999)
        return (1 - occ.reshape(-1, n_l)).astype(np.float32)

    def _visibility(self, o: np.ndarray, depth: np.ndarray, camera: PinholeCamera) -> np.ndarray:
        """(H*W, L) light visibility of the surface points ``o``.

        With ``shadow_stride`` s > 1, shadow rays are cast on every s-th pixel and interpolated;
        pixels where the interpolation is unsure (a shadow boundary or a depth edge nearby) get
        their own exact shadow rays, so shadows stay exact up to features below s pixels.
        """
        s = self.photometric.shadow_stride
        h, w = depth.shape
        if s <= 1 or h < 4 * s or w < 4 * s:
            return self._occlusion_free(o)
        off = s // 2
        ys, xs = np.arange(off, h, s), np.arange(off, w, s)
        gi = (ys[:, None] * w + xs[None, :]).ravel()
        vis_g = self._occlusion_free(o[gi]).reshape(len(ys), len(xs), -1)
        mx, my = self._grid_maps(camera, s)
        depth_g = np.ascontiguousarray(depth[off::s, off::s])
        depth_up = cv2.remap(depth_g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        n_l = vis_g.shape[2]
        vis = np.empty((h, w, n_l), np.float32)
        for li in range(n_l):
            vis[:, :, li] = cv2.remap(np.ascontiguousarray(vis_g[:, :, li]), mx, my, cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REPLICATE)
        unsure = np.any((vis > 0.001) & (vis < 0.999), axis=2)
        unsure |= np.abs(depth_up - depth) > 0.01 + 0.02 * depth
        vis = vis.reshape(h * w, n_l)
        redo = np.flatnonzero(unsure.ravel())
        if redo.size:
            vis[redo] = self._occlusion_free(o[redo])
        return vis

    def _grid_maps(self, camera: PinholeCamera, s: int):
        """cv2.remap maps from full-resolution pixels to the stride-s shadow grid (cached)."""
        key = (camera.width, camera.height, s)
        if getattr(self, "_grid_key", None) != key:
            off = s // 2
            mx = (np.arange(camera.width, dtype=np.float32) - off) / s
            my = (np.arange(camera.height, dtype=np.float32) - off) / s
            self._grid = (np.ascontiguousarray(np.broadcast_to(mx[None, :], (camera.height, camera.width))),
                          np.ascontiguousarray(np.broadcast_to(my[:, None], (camera.height, camera.width))))
            self._grid_key = key
        return self._grid

    # ------------------------------------------------------------------ camera model

    def render(self, camera: PinholeCamera, world_T_cam: np.ndarray, rng: np.random.Generator | None = None,
               *, velocity_world_T_cam: np.ndarray | None = None, exposure: float | None = None,
               drift: tuple[float, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render one frame.

        Args:
            camera: pinhole intrinsics (no distortion is applied here).
            world_T_cam: 4x4 camera-to-world pose at mid-exposure.
            rng: draws exposure / white-balance jitter and sensor noise; None = noiseless.
            velocity_world_T_cam: camera velocity for motion blur (used when
                ``photometric.motion_blur``): either the 4x4 time derivative of
                ``world_T_cam`` or a (6,) twist ``(v_world m/s, omega_world rad/s)``.
            exposure: fixed linear exposure gain instead of auto-exposure.
            drift: ``(log_exposure, log_white_balance (3,))`` offsets to use instead of fresh
                per-frame jitter (sequences pass a smooth :class:`PhotometricDrift`).

        Returns:
            rgb (H, W, 3) uint8 and depth (H, W) float32 z-depth in metres (0 = no hit).
        """
        pm = self.photometric
        rad, depth = self.radiance(camera, world_T_cam)
        if pm.motion_blur and velocity_world_T_cam is not None:
            rad = self._motion_blur(rad, depth, camera, world_T_cam, velocity_world_T_cam)
        if pm.lens_blur_px > 0:
            rad = cv2.GaussianBlur(rad, (0, 0), pm.lens_blur_px)
        if exposure is None:
            exposure = self.auto_exposure(rad)
        wb = np.ones(3, np.float32)
        if drift is not None:
            exposure *= float(np.exp(drift[0]))
            wb = np.exp(np.asarray(drift[1], np.float32)).astype(np.float32)
        elif rng is not None:
            exposure *= float(np.exp(rng.normal(0.0, pm.exposure_jitter)))
            wb = np.exp(rng.normal(0.0, pm.white_balance_jitter, 3)).astype(np.float32)
        x = rad * (exposure * wb)
        if pm.vignetting > 0:
            x *= self._vignette(camera)
        x = np.clip(x, 0.0, 1.0, out=x) ** np.float32(1.0 / GAMMA)
        if pm.tone_contrast > 0:
            x = (1 - pm.tone_contrast) * x + pm.tone_contrast * (x * x * (3 - 2 * x))
        if pm.sharpen > 0:
            x = x + pm.sharpen * (x - cv2.GaussianBlur(x, (0, 0), 1.0))
        img = 255.0 * np.clip(x, 0.0, 1.0)
        if rng is not None:
            std = np.sqrt(pm.read_noise ** 2 + pm.shot_noise ** 2 * img)
            img = img + std * rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(np.round(img), 0, 255).astype(np.uint8), depth

    def _vignette(self, camera: PinholeCamera) -> np.ndarray:
        """(H, W, 1) float32 radial brightness falloff, cached per camera."""
        key = (camera.width, camera.height, camera.cx, camera.cy, self.photometric.vignetting)
        if self._vignette_key != key:
            h, w = camera.height, camera.width
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
            r2 = ((xx - camera.cx) ** 2 + (yy - camera.cy) ** 2) / (0.25 * (w * w + h * h))
            self._vignette_map = (1.0 - self.photometric.vignetting * np.minimum(r2, 1.0))[..., None].astype(np.float32)
            self._vignette_key = key
        return self._vignette_map

    def auto_exposure(self, rad: np.ndarray) -> float:
        """Exposure gain that brings the mean display brightness (after gamma and clipping)
        of radiance (H, W, 3) to ``target_grey``, measured on a subsample of pixels."""
        lum = (rad[::4, ::4] @ np.array([0.2126, 0.7152, 0.0722], np.float32)).ravel()
        gain = (self.photometric.target_grey ** GAMMA) / (float(np.mean(lum)) + 1e-9)
        for _ in range(3):  # mean of x^(1/gamma) is not (mean x)^(1/gamma): correct iteratively
            shown = float(np.mean(np.clip(lum * gain, 0, 1) ** (1 / GAMMA))) + 1e-9
            gain *= (self.photometric.target_grey / shown) ** GAMMA
        return gain

    def _motion_blur(self, rad, depth, camera, world_T_cam, velocity):
        """Average the sharp radiance along each pixel's image motion during the shutter."""
        vel = np.asarray(velocity, np.float64)
        if vel.shape == (4, 4):
            W = vel[:3, :3] @ world_T_cam[:3, :3].T
            omega = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
            v = vel[:3, 3]
        else:
            v, omega = vel[:3], vel[3:6]
        h, w = depth.shape
        from smapkit.core.geometry import backproject, so3_exp

        xc = backproject(depth, camera).astype(np.float32).reshape(-1, 1, 3)   # camera frame at tau = 0
        valid = (depth > 0).reshape(h, w)
        T_exp = self.photometric.exposure_time_s
        R0 = world_T_cam[:3, :3]
        u0, v0 = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))

        def flow(tau):
            # x_tau = R_tau^T (X - c_tau) with R_tau = exp(omega tau) R0, c_tau = c0 + v tau
            Rm = R0.T @ so3_exp(-omega * tau)
            M = np.concatenate([Rm @ R0, (-Rm @ v * tau)[:, None]], axis=1).astype(np.float32)
            x = cv2.transform(xc, M).reshape(-1, 3)
            z = np.maximum(x[:, 2], 1e-3)
            fu = (camera.fx * x[:, 0] / z + camera.cx).reshape(h, w) - u0
            fv = (camera.fy * x[:, 1] / z + camera.cy).reshape(h, w) - v0
            fu[~valid] = 0
            fv[~valid] = 0
            return fu, fv

        fu_end, fv_end = flow(T_exp / 2)
        extent = float(np.percentile(np.hypot(fu_end, fv_end), 99)) * 2
        k = int(np.clip(np.ceil(extent), 1, 24))
        if k <= 1:
            return rad
        acc = np.zeros_like(rad)
        for tau in np.linspace(-T_exp / 2, T_exp / 2, k):
            fu, fv = flow(tau)
            acc += cv2.remap(rad, u0 - fu, v0 - fv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return acc / k


def _mix(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N, K) @ (K, C) for small K, C (cv2.transform; numpy's matmul is slow for these shapes)."""
    if a.shape[1] <= 4 and m.shape[1] <= 4:
        return cv2.transform(np.ascontiguousarray(a).reshape(-1, 1, a.shape[1]),
                             np.ascontiguousarray(m.T)).reshape(-1, m.shape[1])
    return sum(a[:, k:k + 1] * m[k] for k in range(a.shape[1]))


class PhotometricDrift:
    """Smooth exposure and white-balance changes over a sequence, as a camera's auto-exposure
    and auto-white-balance make them: sums of a few random sinusoids (periods 2-10 s) with the
    stationary std of ``photometric.exposure_jitter`` / ``white_balance_jitter``.

    ``drift(t_s) -> (log_exposure, log_white_balance (3,))`` for :meth:`Renderer.render`.
    """

    def __init__(self, photometric: PhotometricConfig, rng: np.random.Generator, components: int = 4):
        self.freq = 1.0 / rng.uniform(2.0, 10.0, (4, components))   # rows: exposure, r, g, b
        self.phase = rng.uniform(0.0, 2 * np.pi, (4, components))
        std = np.array([photometric.exposure_jitter] + [photometric.white_balance_jitter] * 3)
        self.amp = (std * np.sqrt(2.0 / components))[:, None]       # var of sum = std^2
        self.wb0 = rng.normal(0.0, photometric.white_balance_jitter, 3)

    def __call__(self, t_s: float) -> tuple[float, np.ndarray]:
        v = (self.amp * np.sin(2 * np.pi * self.freq * t_s + self.phase)).sum(axis=1)
        return float(v[0]), self.wb0 + v[1:]
