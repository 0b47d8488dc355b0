"""The scene's materials by role (wall, floor, wood, fabric, ...): :class:`Palette` makes
each on demand from :mod:`smapkit.world.materials` and reuses it, so a room has sets."""
from __future__ import annotations

import numpy as np

from smapkit.world import materials as M


class Palette:
    """The scene's materials, created on demand per role and reused (rooms have sets)."""

    # plain walls stay painted plaster: photo wallpaper reads as fine noise from across a room
    PHOTO_ROLES = {"accent", "floor", "wood", "fabric", "rug", "box", "plastic"}

    def __init__(self, rng: np.random.Generator, photo_share: float):
        self.rng = rng
        self.photo_share = photo_share if M.photo_names() else 0.0
        self.materials: list = []
        self.by_role: dict = {}
        self.clutter = 1.0

    def add(self, mat) -> int:
        self.materials.append(mat)
        return len(self.materials) - 1

    def get(self, role: str, variants: int = 2) -> int:
        """A material for ``role``; up to ``variants`` different ones per scene."""
        have = self.by_role.setdefault(role, [])
        if len(have) < variants and (not have or self.rng.random() < 0.5):
            have.append(self.add(self._make(role)))
        return have[int(self.rng.integers(len(have)))]

    def _make(self, role: str):
        r = self.rng
        if role in self.PHOTO_ROLES and r.random() < self.photo_share:
            colour = {"wall": None, "accent": None, "floor": M.WOOD_COLOURS[r.integers(len(M.WOOD_COLOURS))],
                      "wood": M.WOOD_COLOURS[r.integers(len(M.WOOD_COLOURS))],
                      "fabric": M.FABRIC_COLOURS[r.integers(len(M.FABRIC_COLOURS))],
                      "rug": M.FABRIC_COLOURS[r.integers(len(M.FABRIC_COLOURS))],
                      "box": (0.62, 0.46, 0.30),
                      "plastic": M.OBJECT_COLOURS[r.integers(len(M.OBJECT_COLOURS))]}[role]
            scale = {"wall": r.uniform(1.0, 2.5), "accent": r.uniform(1.2, 2.0), "floor": r.uniform(0.8, 2.0),
                     "rug": r.uniform(0.4, 1.2)}.get(role, r.uniform(0.3, 0.8))
            # large surfaces use the texture photos (brick, grass, gravel; walls only faintly,
            # like textured wallpaper); objects use crops of the other photos, like printed
            # packaging or patterned upholstery (a brick photo on a cushion reads as noise)
            surf = M.photo_names("surface")
            pics = [n for n in M.photo_names("picture") if n != "colorwheel"]
            name, contrast = (str(r.choice(pics)) if pics else None), None
            if role == "wall" and surf:
                name, contrast = str(r.choice(surf)), r.uniform(0.06, 0.16)
            elif role == "accent" and "brick" in surf:
                name, contrast = "brick", r.uniform(0.5, 0.9)
            elif role in ("floor", "rug") and surf:  # faint: speckled vinyl, terrazzo, coir mats
                name, contrast = str(r.choice(surf)), r.uniform(0.1, 0.22)
            return M.photo_surface(r, colour=colour, name=name, scale_m=scale, contrast=contrast)
        if role in ("wall", "ceiling"):
            return M.plaster(r, M.PAINT_COLOURS[0] if role == "ceiling" and r.random() < 0.7 else None)
        if role == "accent":
            return [M.tiles, lambda g: M.wood(g, planks=True), M.plaster, M.marble][r.integers(4)](r)
        if role == "floor":
            return [lambda g: M.wood(g, planks=True), M.tiles, M.carpet, M.marble,
                    lambda g: M.wood(g, planks=True)][r.integers(5)](r)
        if role == "wood":
            return M.wood(r)
        if role == "fabric":
            return M.fabric(r)
        if role == "rug":
            return M.carpet(r)
        if role == "box":
            return M.cardboard(r)
        if role == "metal":
            return M.metal(r)
        if role == "stone":
            return M.marble(r)
        if role == "books":
            return M.book_spines(r)
        if role == "leaves":
            return M.leaves(r)
        if role == "white":
            return M.plain(r, (0.9, 0.9, 0.88))
        if role == "dark":
            return M.plain(r, (0.06, 0.06, 0.07))
        if role == "plastic":
            return M.plain(r, M.OBJECT_COLOURS[r.integers(len(M.OBJECT_COLOURS))])
        if role == "soil":
            return M.plain(r, (0.18, 0.13, 0.09), grain=0.25)
        if role == "shade":
            return M.lamp_shade(r)
        if role == "window":
            return M.window_view(r)
        if role == "screen":
            return M.photo_surface(r, colour=(0.4, 0.45, 0.55), scale_m=0.5) if M.photo_names() else M.plain(r, (0.1, 0.12, 0.15))
        if role == "checker":
            return M.checker(r)
        raise ValueError(role)

