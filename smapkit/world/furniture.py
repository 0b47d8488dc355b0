"""Furniture and small objects: each builder takes the scene's palette and generator and
returns a local :class:`~smapkit.world.shapes.Geo` with the footprint centred on the origin,
floor at z = 0, the front facing +y, plus its (width, depth, height).

:data:`WALL_ITEMS` stand against a wall, :data:`CENTRE_ITEMS` in the room (name: (builder,
weight of its draw)); tables, cabinets and shelves carry clutter; :func:`floor_thing` is one
small object on the floor.
"""
from __future__ import annotations

import numpy as np

from smapkit.world import materials as M
from smapkit.world.shapes import Geo, tilted_panel, yaw_pose


def _legs(g, mat, w, d, h, t, inset, round_legs, rng):
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (w / 2 - inset - t / 2), sy * (d / 2 - inset - t / 2)
            if round_legs:
                g.frustum(mat, (x, y, 0), t / 2, t / 2 * rng.uniform(0.7, 1.0), h, n=10, caps=(False, False))
            else:
                g.box(mat, (x, y, h / 2), (t, t, h), skip=("-z",), rng=rng)


def _clutter(g, pal, rng, x0, x1, y0, y1, z, n):
    """Small objects on a surface rectangle at height z (local coordinates)."""
    placed = []
    for _ in range(int(n)):
        kind = rng.integers(9)
        r = rng.uniform(0.03, 0.06)
        ext = {0: 0.09, 1: 0.05, 2: 0.14, 3: 0.16, 4: 0.12, 5: 0.09, 6: 0.15, 7: 0.18, 8: 0.07}[kind]
        for _try in range(8):
            x, y = rng.uniform(x0 + ext, x1 - ext), rng.uniform(y0 + ext, y1 - ext)
            if x1 - x0 < 2 * ext or y1 - y0 < 2 * ext:
                return
            if all(np.hypot(x - px, y - py) > ext + pe for px, py, pe in placed):
                break
        else:
            continue
        placed.append((x, y, ext))
        if kind == 0:  # mug with handle
            m = pal.get("plastic", 4)
            g.frustum(m, (x, y, z), r, r * 1.05, rng.uniform(0.08, 0.11), n=14, caps=(True, False))
            g.box(m, (x + r + 0.01, y, z + 0.05), (0.02, 0.012, 0.05))
        elif kind == 1:  # bottle
            m = pal.get("plastic", 4)
            hb = rng.uniform(0.15, 0.28)
            g.frustum(m, (x, y, z), r * 0.8, r * 0.8, hb, n=12)
            g.frustum(m, (x, y, z + hb), r * 0.8, 0.012, 0.05, n=10, caps=(False, False))
            g.frustum(m, (x, y, z + hb + 0.05), 0.012, 0.012, 0.04, n=8)
        elif kind == 2:  # lying book(s)
            hz = z
            for _ in range(int(rng.integers(1, 4))):
                s = (rng.uniform(0.15, 0.25), rng.uniform(0.11, 0.17), rng.uniform(0.015, 0.04))
                gb = Geo()
                gb.box(pal.get("plastic", 4) if rng.random() < 0.5 else pal.get("books", 2), (0, 0, s[2] / 2), s, rng=rng)
                g.extend(gb, yaw_pose(rng.uniform(-0.4, 0.4), (x, y, hz)))
                hz += s[2]
        elif kind == 3:  # paper sheet(s)
            w, d = 0.21, 0.297
            m = paper(pal, rng, w)
            gp = Geo()
            gp.quad(m, (-w / 2, d / 2, 0.001), (w, 0, 0), (0, -d, 0))
            g.extend(gp, yaw_pose(rng.uniform(0, 2 * np.pi), (x, y, z)))
        elif kind == 4:  # bowl with fruit
            g.frustum(pal.get("plastic", 4), (x, y, z), 0.05, 0.1, 0.06, n=16, caps=(True, False))
            fm = pal.get("plastic", 4)
            for k in range(int(rng.integers(1, 4))):
                a = rng.uniform(0, 2 * np.pi)
                g.blob(fm, (x + 0.03 * np.cos(a), y + 0.03 * np.sin(a), z + 0.07), (0.07, 0.07, 0.07), 1.0, 10, 6)
        elif kind == 5:  # small box
            s = rng.uniform(0.05, 0.14, 3)
            gb = Geo()
            gb.box(pal.get("box", 2) if rng.random() < 0.5 else pal.get("plastic", 4), (0, 0, s[2] / 2), s, rng=rng)
            g.extend(gb, yaw_pose(rng.uniform(0, np.pi), (x, y, z)))
        elif kind == 6:  # laptop / keyboard
            gl = Geo()
            m = pal.get("dark", 1) if rng.random() < 0.6 else pal.get("metal", 2)
            gl.box(m, (0, 0, 0.01), (0.32, 0.22, 0.02))
            if rng.random() < 0.6:
                gl.add(tilted_panel((0, -0.11, 0.02), 0.32, 0.21, 0.008, -1.9), None, m)
            g.extend(gl, yaw_pose(rng.uniform(-0.5, 0.5), (x, y, z)))
        elif kind == 7:  # vase / pot with leaves
            hv = rng.uniform(0.1, 0.22)
            g.frustum(pal.get("plastic", 4), (x, y, z), r, r * 1.3, hv, n=14, caps=(True, False))
            lm = pal.get("leaves", 2)
            for _ in range(int(rng.integers(5, 12))):
                a = rng.uniform(0, 2 * np.pi)
                g.leaf(lm, (x, y, z + hv), (np.cos(a), np.sin(a), rng.uniform(0.5, 2.0)),
                       rng.uniform(0.08, 0.18), rng.uniform(0.03, 0.06), (-np.sin(a), np.cos(a), 0))
        else:  # can / candle / ball
            if rng.random() < 0.5:
                g.frustum(pal.get("plastic", 4), (x, y, z), 0.033, 0.033, 0.115, n=12)
            else:
                g.blob(pal.get("plastic", 4), (x, y, z + 0.05), (0.1, 0.1, 0.1), 1.0, 12, 8)


def paper(pal, rng, width):
    """A printed sheet (scikit-image's page / text photos); up to 3 per scene, reused."""
    have = pal.by_role.setdefault("paper", [])
    if len(have) >= 3 or (have and rng.random() < 0.5):
        return have[int(rng.integers(len(have)))]
    names = [n for n in ("page", "text") if n in M.photo_names()]
    if names:
        mat, _ = M.picture(rng, width, name=str(rng.choice(names)))
    else:
        mat = M.plain(rng, (0.92, 0.92, 0.9))
    have.append(pal.add(mat))
    return have[-1]



def table(pal, rng, round_top=None):
    g = Geo()
    round_top = rng.random() < 0.25 if round_top is None else round_top
    h = rng.uniform(0.70, 0.78)
    top_t = rng.uniform(0.025, 0.05)
    top = pal.get("wood", 3) if rng.random() < 0.8 else pal.get("stone", 1)
    legm = pal.get("metal", 2) if rng.random() < 0.5 else top
    if round_top:
        r = rng.uniform(0.4, 0.6)
        w = d = 2 * r
        g.frustum(top, (0, 0, h - top_t), r, r, top_t, n=32, rng=rng)
        g.frustum(legm, (0, 0, 0.03), 0.03, 0.03, h - top_t - 0.03, n=10, caps=(False, False))
        g.frustum(legm, (0, 0, 0), r * 0.6, r * 0.55, 0.03, n=20)
        rect = (-r * 0.65, r * 0.65, -r * 0.65, r * 0.65)
    else:
        w, d = rng.uniform(0.9, 1.8), rng.uniform(0.6, 1.0)
        g.box(top, (0, 0, h - top_t / 2), (w, d, top_t), rng=rng)
        t = rng.uniform(0.035, 0.07)
        inset = rng.uniform(0.02, 0.1)
        _legs(g, legm, w, d, h - top_t, t, inset, rng.random() < 0.4, rng)
        if rng.random() < 0.5:  # apron boards under the top
            ah = rng.uniform(0.06, 0.1)
            for sy in (-1, 1):
                g.box(legm, (0, sy * (d / 2 - inset - t / 2), h - top_t - ah / 2), (w - 2 * inset - 2 * t, 0.02, ah))
            for sx in (-1, 1):
                g.box(legm, (sx * (w / 2 - inset - t / 2), 0, h - top_t - ah / 2), (0.02, d - 2 * inset - 2 * t, ah))
        rect = (-w / 2, w / 2, -d / 2, d / 2)
    _clutter(g, pal, rng, *rect, h, rng.poisson(3.0 * pal.clutter))
    return g, (w, d, h)


def chair(pal, rng):
    g = Geo()
    if rng.random() < 0.3:  # office chair: star base, column, padded seat and back
        fm, mm = pal.get("fabric", 3), pal.get("dark", 1)
        sh = rng.uniform(0.44, 0.52)
        for k in range(5):
            a = 2 * np.pi * k / 5
            gl = Geo()
            gl.box(mm, (0.15, 0, 0.05), (0.3, 0.04, 0.03))
            gl.blob(mm, (0.29, 0, 0.025), (0.05, 0.05, 0.05), 1.0, 8, 5)
            g.extend(gl, yaw_pose(a, (0, 0, 0)))
        g.frustum(mm, (0, 0, 0.06), 0.025, 0.025, sh - 0.1, n=10, caps=(False, False))
        g.blob(fm, (0, 0, sh - 0.02), (0.48, 0.46, 0.08), 0.25)
        g.box(mm, (0, -0.22, sh + 0.1), (0.04, 0.03, 0.25))
        g.blob(fm, (0, -0.24, sh + 0.33), (0.44, 0.07, 0.42), 0.3)
        return g, (0.6, 0.6, sh + 0.55)
    w = d = rng.uniform(0.4, 0.5)
    sh = rng.uniform(0.43, 0.48)
    frame = pal.get("wood", 3) if rng.random() < 0.6 else pal.get("metal", 2)
    seat = pal.get("fabric", 3) if rng.random() < 0.5 else frame
    t = rng.uniform(0.025, 0.04)
    _legs(g, frame, w, d, sh - 0.03, t, 0.01, rng.random() < 0.5, rng)
    g.box(seat, (0, 0, sh - 0.015), (w, d, 0.03), rng=rng)
    bh = rng.uniform(0.35, 0.5)
    for sx in (-1, 1):  # back uprights
        g.box(frame, (sx * (w / 2 - 0.01 - t / 2), -d / 2 + 0.01 + t / 2, sh + bh / 2), (t, t, bh))
    if rng.random() < 0.5:  # slats
        for k in range(int(rng.integers(2, 5))):
            g.box(frame, (0, -d / 2 + 0.02, sh + bh * (0.35 + 0.6 * k / 4)), (w - 0.04, 0.015, 0.04))
    else:
        g.box(seat, (0, -d / 2 + 0.025, sh + bh * 0.65), (w - 0.02, 0.02, bh * 0.6), rng=rng)
    if rng.random() < 0.4:  # stretchers between legs
        g.box(frame, (0, 0, 0.15), (w - 0.04, 0.015, 0.015))
    return g, (w, d, sh + bh)


def bookshelf(pal, rng):
    g = Geo()
    w, d, h = rng.uniform(0.6, 1.6), rng.uniform(0.25, 0.4), rng.uniform(1.0, 2.1)
    m = pal.get("wood", 3) if rng.random() < 0.7 else pal.get("white", 1)
    t = 0.02
    for sx in (-1, 1):
        g.box(m, (sx * (w / 2 - t / 2), 0, h / 2), (t, d, h), rng=rng)
    g.box(m, (0, -d / 2 + 0.005, h / 2), (w - 2 * t, 0.01, h))
    n = int(rng.integers(2, 6))
    zs = np.linspace(0.05, h - t, n + 1)
    for z in zs:
        g.box(m, (0, 0, z), (w - 2 * t, d - 0.01, t))
    for z0, z1 in zip(zs[:-1], zs[1:]):
        fill_shelf(g, pal, rng, -w / 2 + t, w / 2 - t, -d / 2 + 0.015, d / 2, z0 + t / 2, z1 - z0 - t)
    return g, (w, d, h)


def fill_shelf(g, pal, rng, x0, x1, y0, y1, z, gap):
    """Books in rows with gaps, boxes and ornaments on one shelf board."""
    x = x0 + rng.uniform(0, 0.05)
    book_mats = [pal.get("plastic", 5) for _ in range(3)] + [pal.get("books", 2)]
    while x < x1 - 0.03:
        r = rng.random() * pal.clutter
        if r < 0.55:  # a run of upright books
            for _ in range(int(rng.integers(3, 15))):
                bw = rng.uniform(0.015, 0.05)
                if x + bw > x1:
                    break
                bh = min(gap - 0.01, rng.uniform(0.15, 0.32))
                bd = min(y1 - y0, rng.uniform(0.12, 0.25))
                g.box(book_mats[rng.integers(len(book_mats))], (x + bw / 2, y0 + bd / 2, z + bh / 2), (bw, bd, bh), rng=rng)
                x += bw + rng.uniform(0, 0.004)
        elif r < 0.7:  # box or basket
            bw = rng.uniform(0.12, 0.3)
            if x + bw > x1:
                break
            bh = min(gap - 0.02, rng.uniform(0.08, 0.25))
            g.box(pal.get("box", 2) if rng.random() < 0.5 else pal.get("plastic", 5),
                  (x + bw / 2, (y0 + y1) / 2, z + bh / 2), (bw, (y1 - y0) * 0.85, bh), rng=rng)
            x += bw + 0.01
        elif r < 0.85:  # vase / jar / ball
            rr = rng.uniform(0.03, 0.07)
            if x + 2 * rr > x1:
                break
            if rng.random() < 0.6:
                g.frustum(pal.get("plastic", 5), (x + rr, (y0 + y1) / 2, z), rr, rr * rng.uniform(0.6, 1.2),
                          min(gap - 0.02, rng.uniform(0.08, 0.25)), n=14)
            else:
                g.blob(pal.get("plastic", 5), (x + rr, (y0 + y1) / 2, z + rr), (2 * rr,) * 3, 1.0, 12, 8)
            x += 2 * rr + 0.02
        elif r < 0.92:  # stack of lying books
            s = (rng.uniform(0.15, 0.25), min(y1 - y0, rng.uniform(0.12, 0.2)))
            hz = z
            for _ in range(int(rng.integers(2, 6))):
                bt = rng.uniform(0.015, 0.04)
                if hz + bt > z + gap - 0.01 or x + s[0] > x1:
                    break
                g.box(book_mats[rng.integers(len(book_mats))], (x + s[0] / 2, y0 + s[1] / 2, hz + bt / 2), (s[0], s[1], bt), rng=rng)
                hz += bt
            x += s[0] + 0.01
        else:
            x += rng.uniform(0.05, 0.25)  # empty space


def cabinet(pal, rng, tall=False):
    g = Geo()
    w, d = rng.uniform(0.6, 1.6), rng.uniform(0.4, 0.6)
    h = rng.uniform(1.6, 2.1) if tall else rng.uniform(0.5, 1.0)
    body = pal.get("wood", 3) if rng.random() < 0.5 else pal.get("white", 1)
    front = body if rng.random() < 0.6 else pal.get("plastic", 4)
    handle = pal.get("metal", 2)
    base = 0.08 if rng.random() < 0.5 else 0.0
    if base:
        _legs(g, handle, w, d, base, 0.03, 0.03, True, rng)
    g.box(body, (0, 0, base + (h - base) / 2), (w, d, h - base), rng=rng)
    if rng.random() < 0.5 and not tall:  # drawers
        nd = int(rng.integers(2, 5))
        hh = (h - base - 0.02) / nd
        for k in range(nd):
            zc = base + 0.01 + hh * (k + 0.5)
            g.box(front, (0, d / 2 + 0.008, zc), (w - 0.02, 0.016, hh - 0.008), rng=rng)
            g.box(handle, (0, d / 2 + 0.025, zc + hh * 0.2), (min(0.15, w * 0.3), 0.015, 0.015))
    else:
        nd = int(rng.integers(1, 3)) if w < 1.0 else int(rng.integers(2, 4))
        ww = (w - 0.02) / nd
        for k in range(nd):
            xc = -w / 2 + 0.01 + ww * (k + 0.5)
            g.box(front, (xc, d / 2 + 0.008, base + (h - base) / 2), (ww - 0.006, 0.016, h - base - 0.02), rng=rng)
            hx = xc + (ww / 2 - 0.05) * (1 if k % 2 == 0 else -1)
            g.box(handle, (hx, d / 2 + 0.025, base + (h - base) * (0.55 if tall else 0.75)), (0.015, 0.015, 0.12))
    if not tall:
        _clutter(g, pal, rng, -w / 2, w / 2, -d / 2, d / 2, h, rng.poisson(2.0 * pal.clutter))
    return g, (w, d, h)


def sofa(pal, rng, seats=None):
    g = Geo()
    seats = int(rng.integers(1, 4)) if seats is None else seats
    cw = rng.uniform(0.5, 0.65)
    arm = rng.uniform(0.12, 0.22)
    w, d, h = seats * cw + 2 * arm, rng.uniform(0.8, 0.95), rng.uniform(0.75, 0.9)
    fm = pal.get("fabric", 3)
    cm = fm if rng.random() < 0.7 else pal.get("fabric", 3)
    lm = pal.get("dark", 1) if rng.random() < 0.5 else pal.get("wood", 3)
    _legs(g, lm, w, d, 0.08, 0.04, 0.03, rng.random() < 0.5, rng)
    g.blob(fm, (0, 0, 0.08 + 0.15), (w, d, 0.3), 0.2)
    g.blob(fm, (0, -d / 2 + 0.1, 0.35 + (h - 0.35) / 2), (w, 0.2, h - 0.33), 0.2)
    for sx in (-1, 1):
        g.blob(fm, (sx * (w / 2 - arm / 2), 0.02, 0.08 + 0.3), (arm, d - 0.04, 0.6), 0.25)
    for k in range(seats):
        xc = -w / 2 + arm + cw * (k + 0.5)
        g.blob(cm, (xc, 0.08, 0.45), (cw - 0.02, d - 0.3, 0.16), 0.2)
        g.blob(cm, (xc, -d / 2 + 0.28, 0.6), (cw - 0.04, 0.16, 0.4), 0.25)
    if rng.random() < 0.6:  # throw pillow
        g.blob(pal.get("fabric", 4), (-w / 2 + arm + 0.2, 0.0, 0.62), (0.38, 0.14, 0.36), 0.35)
    return g, (w, d, h)


def desk(pal, rng):
    g, (w, d, h) = table(pal, rng, round_top=False)
    mm = pal.get("dark", 1)
    mw = rng.uniform(0.45, 0.7)
    mh = mw * 0.6
    g.box(mm, (0, -d / 4, h + 0.01), (0.2, 0.15, 0.02))
    g.box(mm, (0, -d / 4 - 0.03, h + 0.02 + 0.12), (0.04, 0.02, 0.24))
    g.box(mm, (0, -d / 4, h + 0.1 + mh / 2), (mw, 0.03, mh))
    scr = pal.get("screen", 2)
    g.quad(scr, (mw / 2 - 0.015, -d / 4 + 0.0155, h + 0.1 + mh - 0.015), (-(mw - 0.03), 0, 0), (0, 0, -(mh - 0.03)))
    return g, (w, d, h + 0.1 + mh)


def plant(pal, rng):
    g = Geo()
    pr = rng.uniform(0.12, 0.25)
    ph = rng.uniform(0.2, 0.45)
    pm = pal.get("plastic", 4) if rng.random() < 0.6 else pal.get("dark", 1)
    g.frustum(pm, (0, 0, 0), pr * 0.75, pr, ph, n=18, caps=(False, False))
    g.frustum(pal.get("soil", 1), (0, 0, ph - 0.03), pr * 0.97, pr * 0.97, 0.0, n=18, caps=(False, True))
    lm = pal.get("leaves", 2)
    height = rng.uniform(0.4, 1.3)
    g.frustum(pal.get("wood", 3), (0, 0, ph - 0.03), 0.012, 0.008, height, n=6, caps=(False, False))
    for _ in range(int(rng.integers(30, 80))):
        z = ph + rng.uniform(0.1, 1.0) * height
        a = rng.uniform(0, 2 * np.pi)
        L = rng.uniform(0.12, 0.35)
        base = (0.01 * np.cos(a), 0.01 * np.sin(a), z)
        g.leaf(lm, base, (np.cos(a), np.sin(a), rng.uniform(-0.2, 1.2)), L, L * rng.uniform(0.25, 0.5),
               (-np.sin(a), np.cos(a), rng.uniform(-0.3, 0.3)))
    spread = 0.35 + 0.2 * height
    return g, (max(2 * pr, spread * 1.6), max(2 * pr, spread * 1.6), ph + height * 1.15)


def floor_lamp(pal, rng):
    g = Geo()
    mm = pal.get("metal", 2)
    h = rng.uniform(1.3, 1.7)
    g.frustum(mm, (0, 0, 0), 0.15, 0.14, 0.03, n=18)
    g.frustum(mm, (0, 0, 0.03), 0.012, 0.012, h - 0.2, n=8, caps=(False, False))
    sr = rng.uniform(0.15, 0.25)
    g.frustum(pal.get("shade", 1), (0, 0, h - 0.25), sr, sr * 0.7, 0.28, n=20, caps=(False, False))
    return g, (2 * sr, 2 * sr, h + 0.03)


def box_stack(pal, rng):
    g = Geo()
    z = 0.0
    w0 = d0 = 0.0
    for _ in range(int(rng.integers(1, 4))):
        s = rng.uniform(0.25, 0.6, 3) * (1.0 if z == 0 else 0.8)
        gb = Geo()
        gb.box(pal.get("box", 3), (0, 0, s[2] / 2), s, rng=rng)
        if rng.random() < 0.4:  # flaps / tape line on top
            gb.box(pal.get("plastic", 4), (0, 0, s[2] + 0.001), (s[0] * 0.95, 0.05, 0.002))
        g.extend(gb, yaw_pose(rng.uniform(-0.3, 0.3), (rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), z)))
        z += s[2]
        w0, d0 = max(w0, s[0]), max(d0, s[1])
    r = 1.2 * max(w0, d0)
    return g, (r, r, z)


def mattress(pal, rng):
    """Padded mats leaning against a wall (as in the EuRoC Vicon room)."""
    g = Geo()
    w, h, t = rng.uniform(0.9, 1.8), rng.uniform(1.2, 2.0), rng.uniform(0.08, 0.2)
    tilt = rng.uniform(0.08, 0.2)
    gm = Geo()
    gm.blob(pal.get("fabric", 3), (0, 0, h / 2), (w, t, h), 0.15, 20, 14)
    c, s = np.cos(tilt), np.sin(tilt)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]  # lean back toward -y (the wall)
    T[:3, 3] = (0, 0.0, t / 2 * s)  # lifted so the back bottom edge rests on the floor, not below it
    g.extend(gm, T)
    d = t + h * s
    g2 = Geo()
    g2.extend(g, yaw_pose(0, (0, d / 2 - t / 2, 0)))
    return g2, (w, d + 0.02, h)


def bin_basket(pal, rng):
    g = Geo()
    r = rng.uniform(0.12, 0.2)
    h = rng.uniform(0.25, 0.5)
    g.frustum(pal.get("plastic", 4) if rng.random() < 0.6 else pal.get("metal", 2), (0, 0, 0), r * 0.8, r, h,
              n=20, caps=(True, False))
    return g, (2 * r, 2 * r, h)


def armchair(pal, rng):
    return sofa(pal, rng, seats=1)


def coffee_table(pal, rng):
    g = Geo()
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.45, 0.7), rng.uniform(0.35, 0.48)
    top = pal.get("wood", 3) if rng.random() < 0.7 else pal.get("stone", 1)
    g.box(top, (0, 0, h - 0.02), (w, d, 0.04), rng=rng)
    _legs(g, top if rng.random() < 0.5 else pal.get("metal", 2), w, d, h - 0.04, 0.04, 0.03, rng.random() < 0.5, rng)
    if rng.random() < 0.5:  # lower shelf
        g.box(top, (0, 0, 0.1), (w - 0.1, d - 0.1, 0.02))
    _clutter(g, pal, rng, -w / 2, w / 2, -d / 2, d / 2, h, rng.poisson(2.0 * pal.clutter))
    return g, (w, d, h)


def pouf(pal, rng):
    g = Geo()
    r, h = rng.uniform(0.2, 0.3), rng.uniform(0.3, 0.45)
    g.blob(pal.get("fabric", 4), (0, 0, h / 2), (2 * r, 2 * r, h), 0.4, 18, 10)
    return g, (2 * r, 2 * r, h)


WALL_ITEMS = {"bookshelf": (bookshelf, 3), "cabinet": (cabinet, 2), "wardrobe": (lambda p, r: cabinet(p, r, True), 1),
              "sofa": (sofa, 1.5), "desk": (desk, 1.5), "plant": (plant, 2), "floor_lamp": (floor_lamp, 1),
              "boxes": (box_stack, 1.5), "mattress": (mattress, 1), "bin": (bin_basket, 1)}
CENTRE_ITEMS = {"table": (table, 3), "coffee_table": (coffee_table, 1), "armchair": (armchair, 1),
                "chair": (chair, 2), "boxes": (box_stack, 1.5), "pouf": (pouf, 1), "plant": (plant, 1),
                "bin": (bin_basket, 0.5)}


def floor_thing(g, pal, rng) -> float:
    """One small object on the floor at the origin; returns its footprint half-size (m)."""
    kind = rng.integers(6)
    if kind == 0:  # bag / backpack
        s = rng.uniform([0.25, 0.12, 0.3], [0.45, 0.25, 0.5])
        g.blob(pal.get("fabric", 4), (0, 0, s[2] / 2), s, 0.5, 14, 8)
        return float(max(s[:2]) / 2)
    if kind == 1:  # pair of shoes
        m = pal.get("dark", 1) if rng.random() < 0.5 else pal.get("plastic", 5)
        for sx in (-1, 1):
            g.blob(m, (sx * 0.06, 0, 0.04), (0.1, 0.28, 0.08), 0.5, 10, 6)
        return 0.16
    if kind == 2:  # ball
        r = rng.uniform(0.08, 0.15)
        g.blob(pal.get("plastic", 5), (0, 0, r), (2 * r,) * 3, 1.0, 16, 10)
        return float(r)
    if kind == 3:  # stack of books or magazines
        z = 0.0
        for _ in range(int(rng.integers(2, 7))):
            s = (rng.uniform(0.18, 0.3), rng.uniform(0.13, 0.22), rng.uniform(0.01, 0.04))
            gb = Geo()
            gb.box(pal.get("plastic", 5) if rng.random() < 0.6 else pal.get("books", 2), (0, 0, s[2] / 2), s, rng=rng)
            g.extend(gb, yaw_pose(rng.normal(0, 0.2), (0, 0, z)))
            z += s[2]
        return 0.18
    if kind == 4:  # small box or crate
        s = rng.uniform(0.15, 0.4, 3)
        g.box(pal.get("box", 3) if rng.random() < 0.6 else pal.get("plastic", 5), (0, 0, s[2] / 2), s, rng=rng)
        return float(max(s[:2]) / 2 * 1.42)
    for k in range(int(rng.integers(1, 4))):  # bottles
        r = rng.uniform(0.03, 0.05)
        m = pal.get("plastic", 5)
        hb = rng.uniform(0.2, 0.3)
        g.frustum(m, (k * 0.1, 0, 0), r, r, hb, n=12)
        g.frustum(m, (k * 0.1, 0, hb), r, 0.012, 0.06, n=10, caps=(False, False))
    return 0.2
