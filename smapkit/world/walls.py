"""Wall items: a door (with a light switch and coat hooks beside it), windows (blinds,
radiators, curtains), wall shelves, a cork board, pictures, a checkerboard, switches and
sockets.

Each ``add_*`` step places its items on a :class:`~smapkit.world.layout.Layout`'s walls
where they are free; the builders make local geometry with x along the wall, y out of it
into the room and z up.
"""
from __future__ import annotations

import numpy as np

from smapkit.world import materials as M
from smapkit.world.furniture import fill_shelf, paper
from smapkit.world.layout import Layout, footprint
from smapkit.world.shapes import Geo, tilted_panel, yaw_pose


def add_door(lay: Layout) -> None:
    """One door on a random wall, its swing area kept free; a light switch beside the handle,
    sometimes coat hooks (with a jacket or bag) on the other side."""
    rng, pal, room = lay.rng, lay.pal, lay.room
    k = int(rng.integers(4))
    dw, dh = 0.9, min(2.05, lay.height - 0.2)
    for _ in range(20):
        s = rng.uniform(0.6, room.length[k] - 0.6)
        if room.wall_free(k, s - dw / 2 - 0.1, s + dw / 2 + 0.1, 0, dh):
            lay.wall_item("door", k, s, 0, _door(pal, rng, dw, dh))
            room.rects.append(footprint(room.frames[k] @ yaw_pose(0, (s, 0.5, 0)), dw + 0.2, 1.0))  # swing area
            if room.wall_free(k, s + dw / 2 + 0.1, s + dw / 2 + 0.26, 1.0, 1.15, pad=0.0):
                lay.wall_item("switch", k, s + dw / 2 + 0.18, 1.0, _wall_fixture(pal, rng, "switch"))
            if rng.random() < 0.5:
                hw = rng.uniform(0.4, 0.8)
                hs = s - dw / 2 - 0.15 - hw / 2
                if room.wall_free(k, hs - hw / 2, hs + hw / 2, 1.0, 1.8):
                    lay.wall_item("hooks", k, hs, 1.6, _coat_hooks(pal, rng, hw))
            return


def _door(pal, rng, dw, dh) -> Geo:
    """A ``dw`` x ``dh`` door in its frame: lock, handle, hinges, flush or panelled, sometimes
    a sign or poster (local: x centred on the door, bottom at z = 0)."""
    gd = Geo()
    fm = pal.get("white", 1) if rng.random() < 0.5 else pal.get("wood", 3)
    dm = pal.get("wood", 3) if rng.random() < 0.5 else pal.get("plastic", 4)
    gd.box(dm, (0, 0.02, dh / 2), (dw, 0.04, dh), rng=rng)
    for sx in (-1, 1):
        gd.box(fm, (sx * (dw / 2 + 0.035), 0.015, (dh + 0.07) / 2), (0.07, 0.03, dh + 0.07))
    gd.box(fm, (0, 0.015, dh + 0.035), (dw, 0.03, 0.07))
    hx = dw / 2 - 0.08
    mm = pal.get("metal", 2)
    gd.box(mm, (hx, 0.046, 1.0), (0.04, 0.012, 0.22))                  # lock plate
    gd.box(pal.get("dark", 1), (hx, 0.0525, 0.92), (0.01, 0.002, 0.02))  # keyhole
    gd.box(mm, (hx, 0.055, 1.0), (0.03, 0.03, 0.06))
    gd.box(mm, (hx - 0.05, 0.08, 1.0), (0.12, 0.02, 0.02))
    for hz in (0.25, dh - 0.3):                                            # hinges
        gd.box(mm, (-dw / 2 + 0.005, 0.042, hz), (0.02, 0.008, 0.1))
    style = rng.integers(3)  # flush, two or four raised panels
    if style:
        cols = 1 if style == 1 else 2
        pw_, ph_ = (dw - 0.12 * (cols + 1)) / cols, (dh - 0.45) / 2
        for c in range(cols):
            for zc in (0.15 + ph_ / 2, dh - 0.15 - ph_ / 2):
                gd.box(dm, (-dw / 2 + 0.12 + pw_ / 2 + c * (pw_ + 0.12), 0.044, zc), (pw_, 0.008, ph_ - 0.1),
                       skip=("-y",), rng=rng)
    if rng.random() < 0.35:  # a sign or poster on the door
        sw_ = rng.uniform(0.15, 0.45)
        smat, sh_ = M.picture(rng, sw_)
        sh_ = min(sh_, 0.6)
        gd.quad(pal.add(smat), (sw_ / 2, 0.049, 1.45 + sh_), (-sw_, 0, 0), (0, 0, -sh_))
    return gd


def add_windows(lay: Layout, num_windows: tuple[int, int]) -> None:
    """``num_windows`` (min, max) windows: bright panes that saturate, sometimes a radiator
    below."""
    rng, room = lay.rng, lay.room
    for _ in range(int(rng.integers(num_windows[0], num_windows[1] + 1))):
        k = int(rng.integers(4))
        ww, wh = rng.uniform(0.8, 1.6), rng.uniform(0.9, 1.4)
        sill = rng.uniform(0.8, 1.0)
        wh = min(wh, lay.height - sill - 0.2)
        for _try in range(20):
            s = rng.uniform(ww / 2 + 0.1, room.length[k] - ww / 2 - 0.1)
            if room.wall_free(k, s - ww / 2, s + ww / 2, sill - 0.1, sill + wh):
                lay.wall_item("window", k, s, 0, _window(lay.pal, rng, ww, wh, sill))
                break


def _window(pal, rng, ww, wh, sill) -> Geo:
    """A ``ww`` x ``wh`` window at height ``sill``: pane, frame, mullion, sometimes a transom,
    venetian blinds, a radiator with fins and curtains; always a sill."""
    gw = Geo()
    gw.quad(pal.get("window", 1), (-ww / 2, 0.003, sill), (ww, 0, 0), (0, 0, wh))
    fm = pal.get("white", 1)
    ft = 0.05
    for sx in (-1, 1):
        gw.box(fm, (sx * (ww / 2 - ft / 2), 0.025, sill + wh / 2), (ft, 0.05, wh))
    for zz in (sill + ft / 2, sill + wh - ft / 2):
        gw.box(fm, (0, 0.025, zz), (ww, 0.05, ft))
    gw.box(fm, (0, 0.025, sill + wh / 2), (0.035, 0.05, wh))  # mullion
    if rng.random() < 0.5:
        gw.box(fm, (0, 0.025, sill + wh * rng.uniform(0.55, 0.7)), (ww, 0.05, 0.035))
    if rng.random() < 0.4:  # venetian blinds, partly raised
        bm = pal.get("white", 1) if rng.random() < 0.6 else pal.get("metal", 2)
        low = sill + wh * rng.uniform(0.0, 0.6)
        z_s = sill + wh - 0.03
        while z_s > low:
            gw.add(tilted_panel((0.0, 0.06, z_s), ww - 0.12, 0.05, 0.002, rng.uniform(0.2, 0.9)), None, bm)
            z_s -= 0.05  # 50 mm office slats
        gw.box(bm, (0, 0.08, sill + wh - 0.01), (ww - 0.1, 0.04, 0.03))
    gw.box(pal.get("white", 1) if rng.random() < 0.5 else pal.get("stone", 1),
           (0, 0.08, sill - 0.015), (ww + 0.1, 0.16, 0.03))
    if rng.random() < 0.6 and sill > 0.75:  # radiator with fins
        rm = pal.get("white", 1)
        rw = min(ww, rng.uniform(0.6, 1.2))
        nf = int(rw / 0.05)
        for f in range(nf):
            gw.box(rm, (-rw / 2 + (f + 0.5) * rw / nf, 0.07, 0.4), (0.025, 0.06, 0.55), skip=("-y",))
        gw.box(rm, (0, 0.07, 0.69), (rw, 0.06, 0.02))
    if rng.random() < 0.5:  # curtains on both sides
        cm = pal.get("fabric", 4)
        for sx in (-1, 1):
            gw.extend(_curtain(cm, rng, 0.4, sill + wh + 0.15), yaw_pose(0, (sx * (ww / 2 + 0.2) - 0.2, 0.08, 0)))
    return gw


def add_wall_shelves(lay: Layout) -> None:
    """1-3 wall shelves with books and ornaments."""
    rng, pal = lay.rng, lay.pal
    for _ in range(int(rng.integers(1, 4))):
        sw, sd = rng.uniform(0.6, 1.4), rng.uniform(0.18, 0.3)
        spot = lay.wall_spot(sw, 0.3, (1.2, max(1.21, min(1.9, lay.height - 0.5))))
        if spot is not None:
            gs = Geo()
            m = pal.get("wood", 3) if rng.random() < 0.6 else pal.get("white", 1)
            gs.box(m, (0, sd / 2, 0.01), (sw, sd, 0.02), rng=rng)
            for sx in (-1, 1):
                gs.box(pal.get("metal", 2), (sx * sw * 0.35, 0.05, -0.05), (0.02, 0.1, 0.1))
            fill_shelf(gs, pal, rng, -sw / 2, sw / 2, 0.0, sd, 0.02, 0.33)
            lay.wall_item("shelf", spot[0], spot[1], spot[2], gs)


def add_cork_board(lay: Layout) -> None:
    """Sometimes a cork (or white) board with pinned sheets."""
    rng, pal = lay.rng, lay.pal
    if rng.random() < 0.6:
        bw, bh = rng.uniform(0.6, 1.2), rng.uniform(0.5, 0.9)
        spot = lay.wall_spot(bw, bh, (0.9, 1.3))
        if spot is not None:
            gb = Geo()
            cork = pal.add(M.cardboard(rng)) if rng.random() < 0.5 else pal.get("white", 1)
            gb.box(pal.get("wood", 3), (0, 0.01, bh / 2), (bw + 0.04, 0.02, bh + 0.04), skip=("-y",))
            gb.quad(cork, (bw / 2, 0.0205, bh), (-bw, 0, 0), (0, 0, -bh))
            for _ in range(int(rng.integers(3, 9))):
                pw_ = rng.uniform(0.1, 0.25)
                ph_ = pw_ * rng.uniform(0.7, 1.45)
                px, pz = rng.uniform(-bw / 2 + pw_ / 2, bw / 2 - pw_ / 2), rng.uniform(ph_, bh)
                pm = paper(pal, rng, pw_) if rng.random() < 0.6 else pal.get("plastic", 5)
                gb.quad(pm, (px + pw_ / 2, 0.021 + rng.uniform(0, 0.002), pz), (-pw_, 0, 0), (0, 0, -ph_))
            lay.wall_item("board", spot[0], spot[1], spot[2], gb)


def add_wall_decorations(lay: Layout, num_pictures: tuple[int, int]) -> None:
    """``num_pictures`` (min, max) pictures (over furniture half the time), sometimes a
    checkerboard, then switches and sockets: 6 tries after the pictures."""
    rng, pal, room, H = lay.rng, lay.pal, lay.room, lay.height
    n_pic = int(rng.integers(num_pictures[0], num_pictures[1] + 1))
    for i in range(n_pic + 6):
        k = int(rng.integers(4))
        kind = "picture" if i < n_pic else ("checker" if i == n_pic and rng.random() < 0.3 else "switch")
        if kind == "picture":
            pw_ = rng.uniform(0.3, 1.1)
            mat, ph_ = M.picture(rng, pw_)
            ph_ = min(ph_, 1.2)
            mat_id = pal.add(mat)
            z = rng.uniform(1.1, max(1.15, min(1.8, H - ph_ - 0.25)))
        elif kind == "checker":
            pw_ = ph_ = rng.uniform(0.3, 0.6)
            mat_id = pal.get("checker", 1)
            pal.materials[mat_id].texel_m = pw_ / pal.materials[mat_id].levels[0].shape[1]
            z = rng.uniform(0.9, 1.5)
        else:
            pw_, ph_ = 0.16, 0.08  # room for a double plate
            mat_id = pal.get("white", 1)
            z = rng.choice([0.3, 1.05])
            kind = "switch" if z > 1 else "socket"
        z0 = z
        for _try in range(15):
            if kind == "picture":  # over furniture half the time
                spot = lay.wall_spot(pw_, ph_, (z0, z0), tries=1)
                if spot is None:
                    continue
                k, s, z = spot
            else:
                s = rng.uniform(pw_ / 2 + 0.1, room.length[k] - pw_ / 2 - 0.1)
            if room.wall_free(k, s - pw_ / 2, s + pw_ / 2, z - 0.05, z + ph_ + 0.05):
                if kind in ("switch", "socket"):
                    g = _wall_fixture(pal, rng, kind)
                else:
                    g = _flat_picture(pal, rng, kind, mat_id, pw_, ph_)
                lay.wall_item(kind, k, s, z, g)
                break


def _flat_picture(pal, rng, kind, mat_id, pw_, ph_) -> Geo:
    """A ``pw_`` x ``ph_`` picture (``mat_id``) on a backing plate or, for most pictures
    (``kind`` ``picture``, not ``checker``), in a frame (local: bottom edge at z = 0)."""
    gp = Geo()
    ft = 0.0 if kind != "picture" or rng.random() < 0.3 else rng.uniform(0.015, 0.05)
    depth = 0.02
    if ft > 0:
        frame = pal.get("dark", 1) if rng.random() < 0.5 else pal.get("wood", 3)
        gp.box(frame, (0, depth / 2, ph_ / 2), (pw_ + 2 * ft, depth, ph_ + 2 * ft), skip=("-y",))
        gp.quad(mat_id, (pw_ / 2, depth + 0.002, ph_), (-pw_, 0, 0), (0, 0, -ph_))
    else:
        gp.box(pal.get("white", 1), (0, depth / 2, ph_ / 2), (pw_, depth, ph_), skip=("-y",))
        gp.quad(mat_id, (pw_ / 2, depth + 0.001, ph_), (-pw_, 0, 0), (0, 0, -ph_))
    return gp


def _wall_fixture(pal, rng, kind: str) -> Geo:
    """A light switch or power socket on a wall plate (local: x along the wall, y out, z up,
    bottom edge at z = 0); single or double."""
    g = Geo()
    n = 2 if rng.random() < 0.35 else 1
    plate = pal.get("white", 1) if rng.random() < 0.8 else pal.get("metal", 2)
    w = 0.08 * n - 0.005 * (n - 1)
    g.box(plate, (0, 0.005, 0.04), (w, 0.01, 0.08), skip=("-y",))
    hole = pal.get("dark", 1)
    for j in range(n):
        x = (j - (n - 1) / 2) * 0.075
        if kind == "switch":
            g.box(plate, (x, 0.013, 0.04), (0.03, 0.006, 0.045), skip=("-y",))
            g.box(hole, (x, 0.0165, 0.052), (0.012, 0.001, 0.003))
        else:
            for sx in (-1, 1):
                g.box(hole, (x + sx * 0.01, 0.0105, 0.04), (0.008, 0.001, 0.008))
    return g


def _coat_hooks(pal, rng, width: float) -> Geo:
    """A board with hooks; some carry a jacket or bag (local: bottom of the board at z = 0)."""
    g = Geo()
    g.box(pal.get("wood", 3) if rng.random() < 0.6 else pal.get("white", 1), (0, 0.01, 0.05),
          (width, 0.02, 0.1), skip=("-y",), rng=rng)
    n = max(2, int(width / 0.15))
    mm = pal.get("metal", 2)
    for j in range(n):
        x = -width / 2 + (j + 0.5) * width / n
        g.box(mm, (x, 0.045, 0.04), (0.015, 0.05, 0.015))
        if rng.random() < 0.45:
            hh = rng.uniform(0.35, 0.8)
            g.blob(pal.get("fabric", 4), (x, 0.09, 0.05 - hh / 2), (rng.uniform(0.25, 0.45), 0.12, hh), 0.45, 12, 8)
    return g


def _curtain(mat, rng, width, height, n=16):
    """A folded curtain hanging from ``height`` down to the floor (local x across, y out)."""
    g = Geo()
    xs = np.linspace(0, width, n + 1)
    ys = 0.03 * np.sin(xs / width * np.pi * rng.uniform(4, 8))
    for i in range(n):
        p0 = np.array([xs[i], ys[i], 0.02])
        p1 = np.array([xs[i + 1], ys[i + 1], 0.02])
        g.quad(mat, p0, p1 - p0, (0, 0, height - 0.02), uv_offset=(xs[i], 0))
    return g
