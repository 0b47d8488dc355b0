"""Surface materials of the synthetic world: procedural and photographic textures.

A :class:`Material` is a mip pyramid of *linear* albedo (float32, HxWx3 in [0, 1]) with a
physical texel size, so a surface's texture coordinates in metres map to texels. Procedural
generators cover what indoor rooms are made of (painted plaster, wood grain and floor
planks, fabric weave, tiles, carpet, cardboard, metal, marble, book spines, leaves);
photographic materials come from the photos that ship inside scikit-image's wheel
(loaded offline; when scikit-image is missing, :func:`photo_names` is empty and the world
is procedural only).

All generators take a ``numpy.random.Generator`` and are deterministic given it.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

GAMMA = 2.2


@dataclass
class Material:
    """A textured Lambertian surface.

    Attributes:
        name: what it depicts, e.g. ``"wood_floor"``.
        levels: mip pyramid of linear albedo, finest first, float32 (h_i, w_i, 3).
        texel_m: metres per texel of level 0 (texture coordinates are in metres).
        wrap: ``"repeat"`` (tileable textures), ``"mirror"`` (photos tiled without seams) or
            ``"clamp"`` (a picture stretched once over its surface).
        emission: unshaded radiance gain: the surface glows with ``albedo * emission``
            (windows, lamp shades); 0 for ordinary surfaces.
        photo: True when the texture comes from a photograph.
    """

    name: str
    levels: list
    texel_m: float
    wrap: str = "repeat"
    emission: float = 0.0
    photo: bool = False
    mean_albedo: np.ndarray = field(init=False)

    def __post_init__(self):
        self.mean_albedo = self.levels[-1].reshape(-1, 3).mean(0).astype(np.float64)


def make_material(name: str, srgb: np.ndarray, texel_m: float, wrap: str = "repeat",
                  emission: float = 0.0, photo: bool = False) -> Material:
    """Material from an sRGB-ish texture (h, w, 3) or (h, w) in [0, 1]."""
    img = np.asarray(srgb, np.float32)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    lin = np.clip(img, 0.0, 1.0) ** GAMMA
    return Material(name, mip_pyramid(lin), float(texel_m), wrap, float(emission), photo)


def mip_pyramid(img: np.ndarray, min_size: int = 4) -> list:
    """Levels of an (h, w, 3) float32 image, each half the previous (area averaged)."""
    levels = [np.ascontiguousarray(img, np.float32)]
    while min(levels[-1].shape[:2]) >= 2 * min_size:
        h, w = levels[-1].shape[:2]
        levels.append(cv2.resize(levels[-1], (w // 2, h // 2), interpolation=cv2.INTER_AREA))
    return levels


_BORDER = {"repeat": cv2.BORDER_WRAP, "mirror": cv2.BORDER_REFLECT, "clamp": cv2.BORDER_REPLICATE}


def _remap_points(tex: np.ndarray, x: np.ndarray, y: np.ndarray, border: int) -> np.ndarray:
    """cv2.remap at N scattered points (maps laid out in rows of 1024, remap's size limit)."""
    n = x.size
    rows = -(-n // 1024)
    mx = np.zeros(rows * 1024, np.float32)
    my = np.zeros(rows * 1024, np.float32)
    mx[:n], my[:n] = x, y
    res = cv2.remap(tex, mx.reshape(rows, 1024), my.reshape(rows, 1024), cv2.INTER_LINEAR, borderMode=border)
    return res.reshape(-1, tex.shape[2])[:n]


def sample_texture(mat: Material, uv_m: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``mat`` at texture coordinates ``uv_m`` (N, 2) metres.

    ``footprint_m`` (N,) is the size of a pixel on the surface; it picks the mip level, so
    distant textures are filtered instead of aliasing. Returns (N, 3) float32 linear albedo.
    """
    n_lev = len(mat.levels)
    lev = np.log2(np.maximum(footprint_m, 1e-9) / mat.texel_m)
    lev = np.clip(np.floor(lev + 0.25), 0, n_lev - 1).astype(np.int8)
    out = np.empty((uv_m.shape[0], 3), np.float32)
    lo, hi = int(lev.min(initial=0)), int(lev.max(initial=0))
    for li in range(lo, hi + 1):
        sel = slice(None) if lo == hi else np.nonzero(lev == li)[0]
        tex = mat.levels[li]
        h, w = tex.shape[:2]
        scale = mat.texel_m * (2.0 ** li)
        x = (uv_m[sel, 0] / scale - 0.5).astype(np.float32)
        y = (uv_m[sel, 1] / scale - 0.5).astype(np.float32)
        if mat.wrap != "clamp":  # bring coordinates into one period; remap's border does the rest
            period = 2 * w if mat.wrap == "mirror" else w
            x = np.mod(x + 0.5, period) - 0.5
            period = 2 * h if mat.wrap == "mirror" else h
            y = np.mod(y + 0.5, period) - 0.5
        if x.size == 0:
            continue
        out[sel] = _remap_points(tex, x, y, _BORDER[mat.wrap])
    return out


# ----------------------------------------------------------------------------- noise


def fractal_noise(rng: np.random.Generator, size: int, beta: float, aniso: tuple = (1.0, 1.0),
                  low_cut: float = 1.0) -> np.ndarray:
    """Tileable (size, size) noise with power spectrum ~ 1/f^beta, zero mean, unit std.

    ``aniso`` stretches the frequency axes (y, x): (1, 8) gives streaks along x.
    """
    fy = np.fft.fftfreq(size)[:, None] * size * aniso[0]
    fx = np.fft.fftfreq(size)[None, :] * size * aniso[1]
    f = np.sqrt(fx * fx + fy * fy)
    amp = 1.0 / np.maximum(f, low_cut) ** (beta / 2.0)
    amp[0, 0] = 0.0
    spec = (rng.standard_normal((size, size)) + 1j * rng.standard_normal((size, size))) * amp
    out = np.real(np.fft.ifft2(spec))
    return ((out - out.mean()) / (out.std() + 1e-12)).astype(np.float32)


def _tint(gray: np.ndarray, colour) -> np.ndarray:
    return np.clip(gray[..., None] * np.asarray(colour, np.float32)[None, None, :], 0, 1)


def _jitter_colour(rng, colour, amount=0.08):
    c = np.asarray(colour, np.float32) * (1 + amount * rng.standard_normal(3)).astype(np.float32)
    return np.clip(c, 0.02, 1.0)


# ----------------------------------------------------------------------------- procedural

PAINT_COLOURS = [(0.92, 0.91, 0.88), (0.88, 0.86, 0.80), (0.85, 0.88, 0.90), (0.80, 0.84, 0.78),
                 (0.93, 0.88, 0.80), (0.75, 0.75, 0.76), (0.90, 0.80, 0.72), (0.70, 0.78, 0.86)]
WOOD_COLOURS = [(0.72, 0.52, 0.32), (0.62, 0.42, 0.25), (0.80, 0.64, 0.44), (0.45, 0.30, 0.18),
                (0.85, 0.72, 0.55), (0.55, 0.38, 0.26), (0.35, 0.22, 0.14)]
FABRIC_COLOURS = [(0.30, 0.32, 0.38), (0.55, 0.20, 0.18), (0.22, 0.35, 0.28), (0.60, 0.58, 0.52),
                  (0.15, 0.16, 0.20), (0.45, 0.40, 0.55), (0.70, 0.60, 0.40), (0.25, 0.40, 0.60)]
OBJECT_COLOURS = [(0.85, 0.15, 0.12), (0.15, 0.35, 0.75), (0.95, 0.80, 0.20), (0.15, 0.60, 0.30),
                  (0.90, 0.90, 0.90), (0.10, 0.10, 0.10), (0.95, 0.50, 0.15), (0.55, 0.25, 0.60),
                  (0.40, 0.75, 0.85), (0.65, 0.65, 0.62)]


def plaster(rng, colour=None, size=256) -> Material:
    """Painted wall / ceiling: nearly flat with faint blotches, grain, paint-roller streaks
    and a few small scuffs and marks (texel 8 mm, 2 m period)."""
    colour = _jitter_colour(rng, colour or PAINT_COLOURS[rng.integers(len(PAINT_COLOURS))], 0.04)
    g = 1 + 0.035 * fractal_noise(rng, size, 2.6) + 0.02 * fractal_noise(rng, size, 0.8)
    g += 0.012 * fractal_noise(rng, size, 2.0, aniso=(1.0, 0.15))   # roller streaks (vertical)
    marks = np.zeros((size, size), np.float32)
    for _ in range(int(rng.integers(6, 16))):
        y0, x0 = rng.integers(0, size, 2)
        ln, th = int(rng.integers(1, 6)), int(rng.integers(1, 3))
        marks[y0:y0 + th, x0:x0 + ln] = rng.uniform(0.3, 1.0)
    g -= 0.12 * cv2.GaussianBlur(marks, (0, 0), 0.7)
    return make_material("plaster", _tint(g, colour), 0.008)


def wood(rng, colour=None, planks: bool = False, size=512) -> Material:
    """Wood with growth rings warped by noise; ``planks`` adds floor boards (texel 2-3 mm)."""
    colour = _jitter_colour(rng, colour or WOOD_COLOURS[rng.integers(len(WOOD_COLOURS))])
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    warp = fractal_noise(rng, size, 3.0, aniso=(1.0, 6.0))
    streak = fractal_noise(rng, size, 1.6, aniso=(1.0, 12.0))
    freq = rng.uniform(25, 60)
    lines = (0.5 + 0.5 * np.sin(2 * np.pi * (y * freq + 1.5 * warp))) ** 5
    fine = fractal_noise(rng, size, 0.8, aniso=(1.0, 20.0))
    # floor boards are worn and varnished: fainter grain than furniture seen up close
    ring = 0.12 if planks else 0.35
    g = 1.0 - ring * lines + (0.05 if planks else 0.08) * streak + (0.02 if planks else 0.04) * fine
    for _ in range(int(rng.integers(0, 4))):  # knots
        ky, kx = rng.uniform(0, 1, 2)
        r = np.hypot((x - kx) * 3, y - ky) * size
        g = g * (1 - 0.35 * np.exp(-(r / rng.uniform(3, 8)) ** 2))
    if planks:
        n_planks = int(rng.integers(4, 8))
        plank = np.floor(y * n_planks).astype(np.int64)
        tint = 1 + 0.15 * rng.standard_normal(n_planks).astype(np.float32)
        g = g * tint[plank]
        edge = np.abs((y * n_planks) % 1.0 - 0.5) > 0.49
        g = np.where(edge, 0.35, g)
        seam_x = rng.uniform(0, 1, n_planks)  # butt joints at a random place per row
        seam = np.abs(((x - seam_x[plank]) % 1.0) - 0.5) > 0.4985
        g = np.where(seam, 0.4, g)
    return make_material("wood_planks" if planks else "wood", _tint(g, colour),
                         (0.0035 if planks else 0.002) * rng.uniform(0.8, 1.25))


def fabric(rng, colour=None, size=256) -> Material:
    """Woven fabric: fine weave, slubs and low-frequency mottling (texel 1 mm)."""
    colour = _jitter_colour(rng, colour or FABRIC_COLOURS[rng.integers(len(FABRIC_COLOURS))])
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    period = float(rng.choice([6, 8]))  # >= 6 texels: the coarser mip levels do not alias into moire
    weave = np.sin(2 * np.pi * x / period) * np.sin(2 * np.pi * y / period)
    g = 0.8 + 0.08 * weave + 0.07 * fractal_noise(rng, size, 1.0) + 0.1 * fractal_noise(rng, size, 3.0)
    if rng.random() < 0.3:  # striped or checked upholstery
        stripes = ((x // rng.integers(16, 48)) % 2).astype(np.float32)
        g = g * (0.8 + 0.35 * stripes)
    return make_material("fabric", _tint(g, colour), 0.0012)


def tiles(rng, size=512) -> Material:
    """Ceramic / stone tiles with grout; per-tile shade variation (0.2-0.6 m tiles)."""
    tile_m = float(rng.choice([0.2, 0.3, 0.4, 0.6]))
    n = int(rng.choice([2, 4]))
    texel = tile_m * n / size
    base = _jitter_colour(rng, [(0.85, 0.84, 0.80), (0.55, 0.53, 0.50), (0.75, 0.65, 0.55),
                                (0.30, 0.30, 0.32), (0.90, 0.90, 0.92)][rng.integers(5)], 0.05)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) * n / size
    tid = (np.floor(y) * n + np.floor(x)).astype(np.int64)
    shade = 1 + 0.12 * rng.standard_normal(n * n).astype(np.float32)
    g = shade[tid] * (1 + 0.06 * fractal_noise(rng, size, 2.2) + 0.02 * fractal_noise(rng, size, 0.8))
    if rng.random() < 0.4:  # checkerboard of two colours
        g = g * np.where((np.floor(x) + np.floor(y)) % 2 == 0, 1.0, 0.55)
    gw = 0.006 / tile_m
    grout = (np.abs(x % 1 - 0.5) > 0.5 - gw) | (np.abs(y % 1 - 0.5) > 0.5 - gw)
    img = _tint(g, base)
    img[grout] = np.float32(0.45)
    return make_material("tiles", img, texel)


def carpet(rng, size=512) -> Material:
    """Carpet or rug: fibre noise plus a woven pattern (stripes, borders, diamonds)."""
    c1 = _jitter_colour(rng, FABRIC_COLOURS[rng.integers(len(FABRIC_COLOURS))])
    # the pattern colour is a muted blend toward the ground colour (rugs are rarely garish)
    c2 = 0.55 * c1 + 0.45 * _jitter_colour(rng, OBJECT_COLOURS[rng.integers(len(OBJECT_COLOURS))])
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    kind = rng.integers(4)
    if kind == 0:
        m = (np.sin(2 * np.pi * x * rng.integers(3, 9)) > 0.3).astype(np.float32)
    elif kind == 1:
        m = ((np.abs((x * 6) % 2 - 1) + np.abs((y * 6) % 2 - 1)) < 0.7).astype(np.float32)
    elif kind == 2:
        m = np.clip(fractal_noise(rng, size, 3.0) * 1.5, 0, 1)
    else:
        m = np.zeros_like(x)
    m = cv2.GaussianBlur(m, (0, 0), 1.2)
    # fibres are far below a texel at viewing distance: faint grain, mostly soft mottling
    fibre = 1 + 0.03 * fractal_noise(rng, size, 0.6) + 0.08 * fractal_noise(rng, size, 2.6)
    img = (c1[None, None] * (1 - m[..., None]) + c2[None, None] * m[..., None]) * fibre[..., None]
    if rng.random() < 0.5:  # speckled flecks (office / gym carpet)
        fl = cv2.GaussianBlur((rng.random((size, size)) < 0.03).astype(np.float32), (0, 0), 0.8) * 4
        img = img * (1 - 0.3 * np.clip(fl, 0, 1))[..., None] if rng.random() < 0.5 else \
            np.clip(img + 0.25 * np.clip(fl, 0, 1)[..., None], 0, 1)
    return make_material("carpet", img, 0.003)


def cardboard(rng, size=256) -> Material:
    """Corrugated cardboard: brown, fibrous streaks, sometimes a tape strip or print."""
    c = _jitter_colour(rng, (0.62, 0.46, 0.30), 0.06)
    g = 1 + 0.05 * fractal_noise(rng, size, 1.5, aniso=(1.0, 10.0)) + 0.05 * fractal_noise(rng, size, 2.5)
    img = _tint(g, c)
    if rng.random() < 0.6:
        r0 = int(rng.integers(0, size - 30))
        img[r0:r0 + int(rng.integers(12, 30))] *= np.float32(1.18)
    if rng.random() < 0.5:
        y, x = np.mgrid[0:size, 0:size]
        r = np.hypot(x - rng.integers(size), y - rng.integers(size))
        img[(r > 20) & (r < 26)] = np.float32(0.15)
    return make_material("cardboard", img, 0.0025)


def metal(rng, colour=None, size=128) -> Material:
    """Painted / brushed metal or plastic: near-uniform with faint streaks."""
    colour = _jitter_colour(rng, colour or [(0.7, 0.7, 0.72), (0.12, 0.12, 0.13), (0.9, 0.9, 0.9),
                                            (0.35, 0.36, 0.4)][rng.integers(4)], 0.03)
    g = 1 + 0.03 * fractal_noise(rng, size, 1.0, aniso=(1.0, 16.0))
    return make_material("metal", _tint(g, colour), 0.002)


def plain(rng, colour, size=64, grain=0.03) -> Material:
    """Painted or plastic object surface: one colour, very faint noise."""
    g = 1 + grain * fractal_noise(rng, size, 2.0)
    return make_material("plain", _tint(g, _jitter_colour(rng, colour, 0.05)), 0.004)


def marble(rng, size=512) -> Material:
    """Stone with turbulent veins (table tops, floors)."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    t = fractal_noise(rng, size, 3.2)
    v = np.abs(np.sin(2 * np.pi * (x * 2 + y + 0.35 * t)))
    g = 0.75 + 0.25 * v ** 0.3 + 0.03 * fractal_noise(rng, size, 1.0)
    base = _jitter_colour(rng, [(0.92, 0.90, 0.87), (0.3, 0.3, 0.32), (0.75, 0.70, 0.65)][rng.integers(3)], 0.03)
    return make_material("marble", _tint(g, base), 0.0015)


def book_spines(rng, size=256) -> Material:
    """A row of book spines: random widths and colours, title bands (texture u along the row)."""
    img = np.zeros((size, size, 3), np.float32)
    x = 0
    while x < size:
        w = int(rng.integers(6, 22))
        c = _jitter_colour(rng, OBJECT_COLOURS[rng.integers(len(OBJECT_COLOURS))], 0.2) * rng.uniform(0.5, 1.0)
        img[:, x:x + w] = c
        for _ in range(int(rng.integers(0, 3))):
            y0 = int(rng.integers(10, size - 30))
            img[y0:y0 + int(rng.integers(3, 14)), x + 1:x + w - 1] = rng.uniform(0.1, 0.95, 3)
        img[:, x:x + 1] *= 0.4
        x += w
    img *= (1 + 0.04 * fractal_noise(rng, size, 1.2))[..., None]
    return make_material("books", img, 0.0012)


def leaves(rng, size=128) -> Material:
    """Foliage: green with veins and light/dark mottling."""
    c = _jitter_colour(rng, [(0.20, 0.45, 0.15), (0.12, 0.30, 0.10), (0.35, 0.55, 0.20)][rng.integers(3)], 0.1)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    g = 0.8 + 0.15 * fractal_noise(rng, size, 2.5) + 0.15 * (np.abs(np.sin(2 * np.pi * (x * 8 + y * 3))) > 0.95)
    return make_material("leaves", _tint(g, c), 0.002)


def checker(rng, squares=8, size=256) -> Material:
    """A black-and-white checkerboard target (as seen in the EuRoC room)."""
    y, x = np.mgrid[0:size, 0:size] * squares // size
    img = np.where((x + y) % 2 == 0, 0.05, 0.92).astype(np.float32)
    return make_material("checkerboard", img, 0.002, wrap="clamp")


def window_view(rng, size=256) -> Material:
    """Bright, blurry outdoor view for window panes (emissive; saturates like real windows)."""
    g = np.clip(0.85 + 0.1 * fractal_noise(rng, size, 3.0), 0, 1)
    sky = np.stack([g * 0.9, g * 0.95, g], -1)
    return make_material("window", sky, 0.01, emission=1.0)


def lamp_shade(rng, size=64) -> Material:
    c = _jitter_colour(rng, [(0.95, 0.92, 0.85), (0.9, 0.85, 0.7)][rng.integers(2)], 0.03)
    return make_material("lamp_shade", _tint(np.ones((size, size), np.float32), c), 0.01, emission=0.6)


# ----------------------------------------------------------------------------- photos

# Photos inside scikit-image's wheel (no download): name -> kind.
# "surface" photos tile as materials; "picture" photos hang on walls as posters. (The Hubble
# deep field and the grainy moon are left out: their speckle is far whiter than anything in
# a room and dominated the spectrum of frames that saw them.)
_PHOTOS = {"brick": "surface", "grass": "surface", "gravel": "surface",
           "astronaut": "picture", "camera": "picture", "coffee": "picture", "chelsea": "picture",
           "rocket": "picture", "immunohistochemistry": "picture",
           "coins": "picture", "page": "picture", "text": "picture", "clock": "picture",
           "retina": "picture", "cell": "picture", "colorwheel": "picture"}


@functools.lru_cache(maxsize=None)
def _load_photo(name: str) -> np.ndarray | None:
    """(h, w, 3) float32 sRGB in [0, 1] at most 512 px, or None if unavailable."""
    try:
        import skimage.data
        img = getattr(skimage.data, name)()
    except Exception:  # scikit-image missing or the photo needs a download
        return None
    img = np.asarray(img)
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    img = img.astype(np.float32)
    img = img / (255.0 if img.max() > 1.5 else 1.0)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    s = 512 / max(img.shape[:2])
    if s < 1:
        img = cv2.resize(img, (int(img.shape[1] * s), int(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


@functools.lru_cache(maxsize=None)
def photo_names(kind: str | None = None) -> tuple[str, ...]:
    """Photos that load offline on this machine (optionally only one ``kind``)."""
    return tuple(n for n, k in _PHOTOS.items() if (kind is None or k == kind) and _load_photo(n) is not None)


def photo_surface(rng, colour=None, name: str | None = None, scale_m: float | None = None,
                  contrast: float | None = None) -> Material:
    """A tiled photographic material: a (tinted, contrast-scaled) photo repeated with mirroring.

    Surface photos (brick, grass, gravel) or crops of the other photos; ``scale_m`` is the
    size of one copy of the photo on the surface, ``contrast`` scales its deviations from
    the mean (random in 0.6-1 by default).
    """
    names = [n for n in photo_names() if n != "colorwheel"]  # its smooth hues tile into a fake plaid
    name = name or str(rng.choice(names))
    img = _load_photo(name)
    h, w = img.shape[:2]
    if _PHOTOS[name] == "picture":  # a random crop of a picture, as print / pattern detail
        ch, cw = int(h * rng.uniform(0.3, 0.6)), int(w * rng.uniform(0.3, 0.6))
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        img = img[y0:y0 + ch, x0:x0 + cw]
    gray = img.mean(axis=2, keepdims=True)
    sat = rng.uniform(0.0, 0.6)
    img = gray + sat * (img - gray)
    contrast = rng.uniform(0.6, 1.0) if contrast is None else contrast
    img = 0.5 + contrast * (img - img.mean())
    colour = np.asarray(colour if colour is not None else
                        _jitter_colour(rng, PAINT_COLOURS[rng.integers(len(PAINT_COLOURS))]), np.float32)
    img = np.clip(img * colour[None, None] * 1.4, 0, 1)
    scale_m = scale_m or rng.uniform(0.4, 1.5)
    return make_material(f"photo_{name}", img, scale_m / max(img.shape[:2]), wrap="mirror", photo=True)


def picture(rng, width_m: float, name: str | None = None) -> tuple[Material, float]:
    """A poster / framed picture ``width_m`` wide: the whole photo once (clamped).

    Returns (material, height_m). Without photos a procedural print stands in.
    """
    names = photo_names("picture")
    if not names:
        img = carpet(rng).levels[0] ** (1 / GAMMA)
    else:
        img = _load_photo(name or str(rng.choice(names)))
    h, w = img.shape[:2]
    return (make_material("picture", img, width_m / w, wrap="clamp", photo=bool(names)),
            width_m * h / w)
