"""Procedural stand-ins for the real Sponza / Bistro assets (metres, +Y up, all Lambertian).

Each is deterministic (fixed numpy seed), vectorised (built well under 2 s), has >= 50k triangles and
is labelled "(proxy)" so tables never pass it off as the real asset:

- ``sponza_proxy`` (penumbra class): open courtyard, two storeys of colonnades with arches, galleries,
  walls, no roof over the courtyard; sun + gradient sky + six lanterns under the arcades.
- ``bistro_interior_proxy`` (firefly class): a room lit only by ~340 tiny festoon bulbs (icosahedra,
  thousands of emissive triangles) and a few pendant lamps; tables, chairs, a bar counter, bottles.
- ``bistro_exterior_proxy``: a street between facades with recessed windows (some lit), >= 100 lamps
  (street lights + festoon bulbs across the street), dusk gradient sky and a weak low sun.

Geometry is built from templates (boxes, tessellated quads, cylinders, icospheres) whose triangles are
oriented outward (right-hand winding); instances are translated / positively scaled copies, so the
orientation survives.  Rooms use inward-facing boxes.
"""
from __future__ import annotations

import numpy as np

from .scene import CameraSpec, Environment, Material, Scene, Sun, make_scene

# --- templates -------------------------------------------------------------------------------------


def _orient(v: np.ndarray, f: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Flip faces whose normal disagrees with ``want`` (F, 3)."""
    t = v[f]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    bad = np.einsum("ij,ij->i", n, want) < 0
    f = f.copy()
    f[bad] = f[bad][:, [0, 2, 1]]
    return f


def _grid(origin, u, v, nu: int, nv: int):
    """Tessellated parallelogram origin + s*u + t*v, normal along u x v."""
    origin, u, v = (np.asarray(a, np.float64) for a in (origin, u, v))
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    S, T = np.meshgrid(s, t, indexing="ij")
    verts = origin + S.reshape(-1, 1) * u + T.reshape(-1, 1) * v
    i = np.arange(nu)[:, None] * (nv + 1) + np.arange(nv)[None, :]
    i = i.reshape(-1)
    a, b, c, d = i, i + (nv + 1), i + (nv + 2), i + 1  # (s,t) (s+1,t) (s+1,t+1) (s,t+1)
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces


def _box_template(n=(1, 1, 1), inward=False):
    """Unit cube [0,1]^3 with faces tessellated n = (nx, ny, nz) cells, outward (or inward) winding."""
    nx, ny, nz = n
    vs, fs, off = [], [], 0
    e = np.eye(3)
    specs = [  # (origin, u, v, nu, nv, outward normal)
        ((0, 0, 0), e[1], e[2], ny, nz, -e[0]), ((1, 0, 0), e[1], e[2], ny, nz, e[0]),
        ((0, 0, 0), e[0], e[2], nx, nz, -e[1]), ((0, 1, 0), e[0], e[2], nx, nz, e[1]),
        ((0, 0, 0), e[0], e[1], nx, ny, -e[2]), ((0, 0, 1), e[0], e[1], nx, ny, e[2]),
    ]
    for o, u, v, nu, nv, out in specs:
        gv, gf = _grid(o, u, v, nu, nv)
        gf = _orient(gv, gf, np.broadcast_to(-out if inward else out, (len(gf), 3)))
        vs.append(gv)
        fs.append(gf + off)
        off += len(gv)
    return np.concatenate(vs), np.concatenate(fs)


def _cylinder_template(nseg=16, nring=1, caps=True):
    """Unit cylinder radius 1, y in [0, 1], outward winding."""
    ang = np.linspace(0.0, 2 * np.pi, nseg + 1)[:-1]
    ys = np.linspace(0.0, 1.0, nring + 1)
    ring = np.stack([np.cos(ang), np.zeros(nseg), np.sin(ang)], 1)
    v = np.concatenate([ring + np.array([0.0, y, 0.0]) for y in ys])
    j = np.arange(nseg)
    f = []
    for r in range(nring):
        a, b = r * nseg + j, r * nseg + (j + 1) % nseg
        c, d = b + nseg, a + nseg
        f += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    f = np.concatenate(f)
    want = v[f].mean(1) * np.array([1.0, 0.0, 1.0])
    f = _orient(v, f, want)
    if caps:
        top = len(v)
        v = np.concatenate([v, [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
        bot_f = np.stack([np.full(nseg, top), j, (j + 1) % nseg], 1)
        top_f = np.stack([np.full(nseg, top + 1), nring * nseg + j, nring * nseg + (j + 1) % nseg], 1)
        bot_f = _orient(v, bot_f, np.tile([0.0, -1.0, 0.0], (nseg, 1)))
        top_f = _orient(v, top_f, np.tile([0.0, 1.0, 0.0], (nseg, 1)))
        f = np.concatenate([f, bot_f, top_f])
    return v, f


def _icosphere_template(subdiv=0):
    """Unit icosphere (20 * 4**subdiv faces), outward winding."""
    p = (1 + 5**0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], np.float64)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdiv):  # midpoint split (duplicate midpoints are harmless for rendering)
        t = v[f]
        m = np.stack([(t[:, 0] + t[:, 1]), (t[:, 1] + t[:, 2]), (t[:, 2] + t[:, 0])], 1)
        m /= np.linalg.norm(m, axis=2, keepdims=True)
        allv = np.concatenate([t, m], 1).reshape(-1, 3)  # 6 per face: a b c ab bc ca
        b = (np.arange(len(f)) * 6)[:, None]
        f = np.concatenate([b + [0, 3, 5], b + [3, 1, 4], b + [5, 4, 2], b + [3, 4, 5]])
        v = allv
    return v, _orient(v, f, v[f].mean(1))


class _Mesh:
    """Accumulates (vertices, faces, face material)."""

    def __init__(self):
        self.v, self.f, self.m, self.n = [], [], [], 0

    def add(self, v, f, mat):
        v = np.asarray(v, np.float64).reshape(-1, 3)
        f = np.asarray(f, np.int64).reshape(-1, 3)
        self.v.append(v)
        self.f.append(f + self.n)
        self.m.append(np.broadcast_to(np.asarray(mat, np.int64), (len(f),)))
        self.n += len(v)

    def instances(self, template, lo, size, mat):
        """Copies of a unit-frame template scaled by ``size`` (N, 3) and moved to ``lo`` (N, 3)."""
        tv, tf = template
        lo = np.atleast_2d(np.asarray(lo, np.float64))
        size = np.broadcast_to(np.asarray(size, np.float64), lo.shape)
        v = tv[None] * size[:, None] + lo[:, None]
        f = tf[None] + (np.arange(len(lo)) * len(tv))[:, None, None]
        mat = np.asarray(mat, np.int64)
        if mat.ndim == 1:  # one material per instance
            mat = np.repeat(mat, len(tf))
        self.add(v, f, mat)

    def boxes(self, lo, hi, mat, n=(1, 1, 1), inward=False):
        lo = np.atleast_2d(np.asarray(lo, np.float64))
        hi = np.atleast_2d(np.asarray(hi, np.float64))
        self.instances(_box_template(n, inward), lo, hi - lo, mat)

    def quad(self, origin, u, v, nu, nv, mat):
        gv, gf = _grid(origin, u, v, nu, nv)
        self.add(gv, gf, mat)

    def arrays(self):
        return np.concatenate(self.v), np.concatenate(self.f), np.concatenate(self.m)


# --- sponza_proxy ----------------------------------------------------------------------------------

# Sun: 0.5 deg radius, sunlit sandstone floor ~2 at exposure 1 (E = L * solid angle * cos).
_SUN_DIR = (0.30, 1.0, 0.45)
_SUN_RAD = (45000.0, 42000.0, 37000.0)
_SKY = Environment(zenith=(0.45, 0.65, 1.15), horizon=(0.95, 0.98, 1.0), ground=(0.25, 0.22, 0.18))


def sponza_proxy() -> Scene:
    S, STONE2, ROOF, CLOTH_R, CLOTH_B, LANTERN = 0, 1, 2, 3, 4, 5
    mats = [Material((0.66, 0.58, 0.46), name="sandstone"), Material((0.55, 0.50, 0.42), name="stone_dark"),
            Material((0.50, 0.32, 0.24), name="roof"), Material((0.55, 0.12, 0.10), name="cloth_red"),
            Material((0.12, 0.20, 0.45), name="cloth_blue"),
            Material((0.8, 0.8, 0.8), emission=(110.0, 80.0, 42.0), name="lantern")]
    m = _Mesh()
    X0, X1, Z0, Z1, H = -16.0, 16.0, -9.0, 9.0, 12.0
    CZ = 5.0  # colonnade line |z| = CZ; courtyard |z| < CZ open to the sky
    m.quad((X0, 0, Z0), (0, 0, Z1 - Z0), (X1 - X0, 0, 0), 90, 160, S)  # floor, normal +y
    # outer walls facing inward
    m.quad((X0, 0, Z0), (X1 - X0, 0, 0), (0, H, 0), 64, 24, S)  # z = Z0 wall, normal +z
    m.quad((X0, 0, Z1), (0, H, 0), (X1 - X0, 0, 0), 64, 24, S)  # z = Z1, normal -z
    m.quad((X0, 0, Z0), (0, H, 0), (0, 0, Z1 - Z0), 24, 36, S)  # x = X0, normal +x
    m.quad((X1, 0, Z0), (0, 0, Z1 - Z0), (0, H, 0), 36, 24, S)  # x = X1, normal -x
    # parapet / wall caps (thick boxes on top of the walls)
    m.boxes([[X0 - 0.5, H, Z0 - 0.5], [X0 - 0.5, H, Z1 - 0.5], [X0 - 0.5, H, Z0], [X1 - 0.5, H, Z0]],
            [[X1 + 0.5, H + 0.6, Z0 + 0.5], [X1 + 0.5, H + 0.6, Z1 + 0.5], [X0 + 0.5, H + 0.6, Z1],
             [X1 + 0.5, H + 0.6, Z1]], STONE2)
    xs = np.arange(-13.5, 13.6, 3.0)  # 10 columns per side per storey
    storeys = [(0.0, 3.2, 0.36, 4.6), (4.6, 7.0, 0.28, 8.3)]  # (base, capital, radius, slab top)
    cyl = _cylinder_template(32, 6)
    for base, cap, rad, top in storeys:
        for side in (-1.0, 1.0):
            z = side * CZ
            lo = np.stack([xs, np.full_like(xs, base + 0.3), np.full_like(xs, z)], 1)
            m.instances(cyl, lo, (rad, cap - base - 0.6, rad), STONE2)
            # plinths and capitals
            m.boxes(np.stack([xs - rad - 0.12, np.full_like(xs, base), np.full_like(xs, z - rad - 0.12)], 1),
                    np.stack([xs + rad + 0.12, np.full_like(xs, base + 0.3), np.full_like(xs, z + rad + 0.12)], 1),
                    STONE2)
            m.boxes(np.stack([xs - rad - 0.15, np.full_like(xs, cap - 0.3), np.full_like(xs, z - rad - 0.15)], 1),
                    np.stack([xs + rad + 0.15, np.full_like(xs, cap), np.full_like(xs, z + rad + 0.15)], 1),
                    STONE2)
            # arches: voussoir boxes along a semicircle between neighbouring columns
            span = 3.0 - 2 * (rad + 0.15)
            r_arch = span / 2
            k = np.arange(10)
            th = np.pi * (k + 0.5) / 10
            cx = (xs[:-1, None] + 1.5) + r_arch * np.cos(th)[None]
            cy = (cap - 0.0) + r_arch * np.sin(th)[None] * 0.55
            w = np.pi * r_arch / 10 * 0.6
            cx, cy = cx.reshape(-1), np.broadcast_to(cy, (len(xs) - 1, 10)).reshape(-1)
            m.boxes(np.stack([cx - w, cy - 0.12, np.full_like(cx, z - rad)], 1),
                    np.stack([cx + w, cy + 0.5, np.full_like(cx, z + rad)], 1), S)
            # spandrel wall above the arches up to the slab
            y_sp = cap + r_arch * 0.55
            zz = z - rad
            m.boxes([[X0, y_sp + 0.3, zz]], [[X1, top, zz + 2 * rad]], S, n=(64, 2, 1))
            # gallery slab (arcade ceiling / upper floor) from the colonnade to the outer wall
            zin, zout = (z + rad, Z1) if side > 0 else (Z0, z - rad)
            m.boxes([[X0, top - 0.35, zin]], [[X1, top, zout]], S, n=(64, 1, 8))
            # balustrade on the upper gallery
            if base > 0:
                m.boxes([[X0, top, z - 0.15]], [[X1, top + 1.0, z + 0.15]], STONE2, n=(64, 2, 1))
    # sloping gallery roofs on top (outside the courtyard), terracotta
    for side in (-1.0, 1.0):
        zin, zout = (CZ, Z1) if side > 0 else (Z0, -CZ)
        m.boxes([[X0, H - 0.6, zin]], [[X1, H, zout]], ROOF, n=(32, 1, 4))
    # hanging cloth banners between the upper columns (cast soft-edged shadows)
    rng = np.random.default_rng(7)
    bx = xs[:-1] + 1.5
    for side in (-1.0, 1.0):
        z = side * (CZ - 0.45)
        lo = np.stack([bx - 0.9, np.full_like(bx, 5.4) - rng.uniform(0.0, 0.6, len(bx)), np.full_like(bx, z - 0.02)], 1)
        hi = np.stack([bx + 0.9, np.full_like(bx, 8.0), np.full_like(bx, z + 0.02)], 1)
        m.boxes(lo, hi, np.where(np.arange(len(bx)) % 2 == 0, CLOTH_R, CLOTH_B))
    # a few plant pots / urns in the courtyard (cylinders)
    pots = np.array([[-9.0, 0.0, -2.5], [-3.0, 0.0, 2.5], [3.0, 0.0, -2.5], [9.0, 0.0, 2.5]])
    m.instances(_cylinder_template(24, 3), pots, (0.45, 0.8, 0.45), STONE2)
    # six lanterns under the ground-floor arcades: quads facing down just under the slab underside
    y_l = storeys[0][3] - 0.35 - 0.05
    for x in (-9.0, 0.0, 9.0):
        for zc in (-7.0, 7.0):
            m.quad((x - 0.2, y_l, zc - 0.2), (0.4, 0, 0), (0, 0, 0.4), 1, 1, LANTERN)  # normal -y
    v, f, fm = m.arrays()
    return make_scene(v, f, fm, mats,
                      CameraSpec(origin=(-13.0, 1.7, 0.5), target=(4.0, 4.5, -0.5), vfov_deg=60.0),
                      sun=Sun(_SUN_DIR, _SUN_RAD, angular_radius_deg=0.5), env=_SKY,
                      name="sponza_proxy", label="Sponza-like courtyard (proxy)", exposure=1.0)


# --- bistro_interior_proxy -------------------------------------------------------------------------


def _bulb_colours(rng, n, base, spread=0.35):
    k = rng.uniform(1 - spread, 1 + spread, (n, 1))
    tint = rng.uniform(0.9, 1.1, (n, 3))
    return np.asarray(base)[None] * k * tint


def bistro_interior_proxy() -> Scene:
    rng = np.random.default_rng(1234)
    WALL, FLOOR, WOOD, DARK, CEIL, GLASS, CLOTH, METAL = range(8)
    mats = [Material((0.62, 0.52, 0.40), name="plaster"), Material((0.35, 0.22, 0.14), name="floor_wood"),
            Material((0.45, 0.28, 0.16), name="wood"), Material((0.12, 0.10, 0.09), name="dark_wood"),
            Material((0.70, 0.66, 0.60), name="ceiling"), Material((0.20, 0.35, 0.22), name="bottle_glass"),
            Material((0.55, 0.10, 0.10), name="red_cloth"), Material((0.30, 0.30, 0.32), name="metal")]
    m = _Mesh()
    X0, X1, Y1, Z0, Z1 = -8.0, 8.0, 3.6, -5.0, 5.0
    m.quad((X0, 0, Z0), (0, 0, Z1 - Z0), (X1 - X0, 0, 0), 50, 80, FLOOR)  # floor +y
    m.quad((X0, Y1, Z0), (X1 - X0, 0, 0), (0, 0, Z1 - Z0), 80, 50, CEIL)  # ceiling -y
    m.quad((X0, 0, Z0), (X1 - X0, 0, 0), (0, Y1, 0), 80, 18, WALL)  # +z
    m.quad((X0, 0, Z1), (0, Y1, 0), (X1 - X0, 0, 0), 18, 80, WALL)  # -z
    m.quad((X0, 0, Z0), (0, Y1, 0), (0, 0, Z1 - Z0), 18, 50, WALL)  # +x
    m.quad((X1, 0, Z0), (0, 0, Z1 - Z0), (0, Y1, 0), 50, 18, WALL)  # -x
    # wainscot panels along the walls
    m.boxes([[X0, 0, Z0], [X0, 0, Z1 - 0.05], [X0, 0, Z0], [X1 - 0.05, 0, Z0]],
            [[X1, 1.0, Z0 + 0.05], [X1, 1.0, Z1], [X0 + 0.05, 1.0, Z1], [X1, 1.0, Z1]], DARK, n=(40, 3, 1))
    # ceiling beams
    bz = np.linspace(Z0 + 1.0, Z1 - 1.0, 5)
    m.boxes(np.stack([np.full(5, X0), np.full(5, Y1 - 0.3), bz - 0.12], 1),
            np.stack([np.full(5, X1), np.full(5, Y1), bz + 0.12], 1), DARK, n=(40, 1, 1))
    # bar counter along the back wall (z = Z1) with shelves and bottles
    m.boxes([[-5.0, 0.0, 3.2]], [[5.0, 1.1, 3.9]], DARK, n=(40, 4, 3))
    m.boxes([[-5.2, 1.1, 3.1]], [[5.2, 1.16, 4.0]], WOOD, n=(40, 1, 3))
    sh_y = np.array([1.5, 2.0, 2.5])
    m.boxes(np.stack([np.full(3, -4.5), sh_y, np.full(3, 4.65)], 1),
            np.stack([np.full(3, 4.5), sh_y + 0.04, np.full(3, 5.0)], 1), WOOD, n=(20, 1, 1))
    nb = 90
    bxp = np.tile(np.linspace(-4.3, 4.3, 30), 3)
    byp = np.repeat(sh_y + 0.04, 30)
    m.instances(_cylinder_template(10, 2), np.stack([bxp, byp, np.full(nb, 4.82)], 1),
                np.stack([np.full(nb, 0.04), rng.uniform(0.22, 0.34, nb), np.full(nb, 0.04)], 1), GLASS)
    # bar stools
    sx = np.linspace(-4.2, 4.2, 10)
    m.instances(_cylinder_template(16, 1), np.stack([sx, np.full(10, 0.0), np.full(10, 2.7)], 1),
                (0.04, 0.72, 0.04), METAL)
    m.instances(_cylinder_template(16, 1), np.stack([sx, np.full(10, 0.72), np.full(10, 2.7)], 1),
                (0.2, 0.06, 0.2), CLOTH)
    # tables (top + 4 legs) and chairs (seat, back, 4 legs) on a jittered grid
    tx, tz = np.meshgrid(np.linspace(-6.5, 6.5, 6), np.linspace(-3.8, 1.4, 4))
    tx = tx.reshape(-1) + rng.uniform(-0.25, 0.25, tx.size)
    tz = tz.reshape(-1) + rng.uniform(-0.2, 0.2, tz.size)
    nt = len(tx)
    m.boxes(np.stack([tx - 0.4, np.full(nt, 0.72), tz - 0.4], 1), np.stack([tx + 0.4, np.full(nt, 0.76), tz + 0.4], 1),
            WOOD, n=(2, 1, 2))
    leg_off = np.array([[-0.33, -0.33], [0.33, -0.33], [-0.33, 0.33], [0.33, 0.33]])
    lx = (tx[:, None] + leg_off[None, :, 0]).reshape(-1)
    lz = (tz[:, None] + leg_off[None, :, 1]).reshape(-1)
    m.boxes(np.stack([lx - 0.03, np.zeros_like(lx), lz - 0.03], 1), np.stack([lx + 0.03, np.full_like(lx, 0.72), lz + 0.03], 1), DARK)
    # chairs: 4 per table, facing the table
    dirs = np.array([[0.0, -1.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]])
    cx = (tx[:, None] + 0.65 * dirs[None, :, 0]).reshape(-1)
    cz = (tz[:, None] + 0.65 * dirs[None, :, 1]).reshape(-1)
    dx = np.tile(dirs[:, 0], nt)
    dz = np.tile(dirs[:, 1], nt)
    nc = len(cx)
    m.boxes(np.stack([cx - 0.2, np.full(nc, 0.44), cz - 0.2], 1), np.stack([cx + 0.2, np.full(nc, 0.48), cz + 0.2], 1), WOOD)
    bxc, bzc = cx + 0.19 * dx, cz + 0.19 * dz
    hx = np.where(dx != 0, 0.02, 0.2)
    hz = np.where(dz != 0, 0.02, 0.2)
    m.boxes(np.stack([bxc - hx, np.full(nc, 0.48), bzc - hz], 1), np.stack([bxc + hx, np.full(nc, 0.95), bzc + hz], 1), WOOD)
    clx = (cx[:, None] + 0.17 * np.array([-1, 1, -1, 1])[None]).reshape(-1)
    clz = (cz[:, None] + 0.17 * np.array([-1, -1, 1, 1])[None]).reshape(-1)
    m.boxes(np.stack([clx - 0.02, np.zeros_like(clx), clz - 0.02], 1), np.stack([clx + 0.02, np.full_like(clx, 0.44), clz + 0.02], 1), DARK)
    # festoon bulbs: 12 sagging strings across the room (along x), 28 bulbs each = 336 bulbs
    n_str, n_per = 12, 28
    zs = np.linspace(Z0 + 0.5, Z1 - 1.6, n_str)
    s = np.linspace(0.0, 1.0, n_per + 2)[1:-1]
    bx = X0 + 0.3 + (X1 - X0 - 0.6) * s
    sag = 0.35 * 4 * s * (1 - s)
    BX = np.tile(bx, n_str)
    BZ = np.repeat(zs, n_per) + 0.1 * np.sin(np.tile(s, n_str) * 9.0)
    BY = np.tile(Y1 - 0.35 - sag, n_str) - 0.06
    n_bulbs = len(BX)
    r_b = 0.03
    bulb_rad = _bulb_colours(rng, n_bulbs, (95.0, 68.0, 34.0))
    # the wires: thin boxes per string segment
    m.boxes(np.stack([np.full(n_str, X0), np.full(n_str, Y1 - 0.37), zs - 0.005], 1),
            np.stack([np.full(n_str, X1), np.full(n_str, Y1 - 0.36), zs + 0.005], 1), DARK)
    base_mat = len(mats)
    for i in range(n_bulbs):
        mats.append(Material((0.9, 0.9, 0.9), emission=tuple(bulb_rad[i]), name=f"bulb{i}"))
    m.instances(_icosphere_template(0), np.stack([BX, BY, BZ], 1), r_b, base_mat + np.arange(n_bulbs))
    # pendant lamps over the bar: shade (open cylinder, dark) + a brighter bulb
    px = np.linspace(-4.0, 4.0, 5)
    pl = np.stack([px, np.full(5, 2.35), np.full(5, 3.55)], 1)
    m.instances(_cylinder_template(24, 2, caps=False), pl, (0.18, 0.22, 0.18), METAL)
    m.boxes(np.stack([px - 0.005, np.full(5, 2.57), np.full(5, 3.545)], 1),
            np.stack([px + 0.005, np.full(5, Y1), np.full(5, 3.555)], 1), DARK)
    mats.append(Material((0.9, 0.9, 0.9), emission=(220.0, 160.0, 80.0), name="pendant_bulb"))
    m.instances(_icosphere_template(1), pl + np.array([0.0, 0.08, 0.0]), 0.05, len(mats) - 1)
    v, f, fm = m.arrays()
    return make_scene(v, f, fm, mats,
                      CameraSpec(origin=(-7.2, 1.6, -4.2), target=(2.0, 1.4, 2.5), vfov_deg=60.0),
                      name="bistro_interior_proxy", label="Bistro-like interior (proxy)", exposure=1.0)


# --- bistro_exterior_proxy -------------------------------------------------------------------------


def _facade_cell_template(w, h, a0, a1, b0, b1, depth):
    """One facade cell in local (along, up, out): wall frame around a window recess.

    Returns (verts, faces, is_pane) with faces oriented towards +out (the street) for the frame and
    into the recess for the reveals and the pane.
    """
    vs, fs, pane, off = [], [], [], 0
    E = np.eye(3)

    def q(o, u, v, want, is_pane=False):
        nonlocal off
        gv, gf = _grid(o, u, v, 1, 1)
        gf = _orient(gv, gf, np.broadcast_to(want, (len(gf), 3)))
        vs.append(gv)
        fs.append(gf + off)
        pane.extend([is_pane] * len(gf))
        off += len(gv)

    out = E[2]
    q((0, 0, 0), (w, 0, 0), (0, b0, 0), out)
    q((0, b1, 0), (w, 0, 0), (0, h - b1, 0), out)
    q((0, b0, 0), (a0, 0, 0), (0, b1 - b0, 0), out)
    q((a1, b0, 0), (w - a1, 0, 0), (0, b1 - b0, 0), out)
    d = (0, 0, -depth)
    q((a0, b0, 0), (a1 - a0, 0, 0), d, E[1])  # sill, faces up
    q((a0, b1, 0), (a1 - a0, 0, 0), d, -E[1])  # lintel, faces down
    q((a0, b0, 0), (0, b1 - b0, 0), d, E[0])  # left reveal faces +along
    q((a1, b0, 0), (0, b1 - b0, 0), d, -E[0])
    q((a0, b0, -depth), (a1 - a0, 0, 0), (0, b1 - b0, 0), out, True)  # pane
    return np.concatenate(vs), np.concatenate(fs), np.array(pane)


def bistro_exterior_proxy() -> Scene:
    rng = np.random.default_rng(4321)
    ROAD, WALK, WALL_A, WALL_B, GLASS, DARK, AWN, ROOFM, TABLE = range(9)
    mats = [Material((0.18, 0.17, 0.16), name="cobbles"), Material((0.40, 0.38, 0.35), name="sidewalk"),
            Material((0.62, 0.55, 0.45), name="facade_a"), Material((0.50, 0.42, 0.36), name="facade_b"),
            Material((0.05, 0.06, 0.07), name="window"), Material((0.08, 0.08, 0.08), name="iron"),
            Material((0.45, 0.10, 0.08), name="awning"), Material((0.30, 0.25, 0.22), name="roof"),
            Material((0.35, 0.30, 0.25), name="table")]
    LIT = len(mats)
    mats.append(Material((0.1, 0.1, 0.1), emission=(3.0, 2.2, 1.2), name="lit_window"))
    m = _Mesh()
    Z0, Z1, W, WALK_W = -45.0, 45.0, 6.0, 2.0
    m.quad((-W + WALK_W, 0, Z0), (0, 0, Z1 - Z0), (2 * (W - WALK_W), 0, 0), 260, 60, ROAD)  # road +y
    for side in (-1.0, 1.0):  # raised sidewalks
        x_in, x_out = side * (W - WALK_W), side * W
        m.boxes([[min(x_in, x_out), 0.0, Z0]], [[max(x_in, x_out), 0.15, Z1]], WALK, n=(6, 1, 180))
    # facades with recessed windows: 4 storeys x 36 cells per side
    cw, ch, n_c, n_f = 2.5, 3.2, 36, 4
    cv, cf, cpane = _facade_cell_template(cw, ch, 0.6, 1.9, 0.9, 2.6, 0.25)
    for side in (-1.0, 1.0):
        x_f = side * W
        # local (along, up, out) -> world; out points to the street (-side * x)
        along = np.array([0.0, 0.0, 1.0]) * (-side)
        ax = np.stack([along, [0.0, 1.0, 0.0], [-side, 0.0, 0.0]])  # rows: local axes in world
        flip = np.linalg.det(ax) < 0
        ff = cf[:, [0, 2, 1]] if flip else cf
        iz, iy = np.meshgrid(np.arange(n_c), np.arange(n_f), indexing="ij")
        iz, iy = iz.reshape(-1), iy.reshape(-1)
        # cell origin: along runs -side*z, so start at the end where along coordinate is 0
        z_start = Z0 if side < 0 else Z1
        origins = np.stack([np.full(iz.shape, x_f), 0.15 + iy * ch, z_start + along[2] * iz * cw], 1)
        wv = (cv @ ax)[None] + origins[:, None]
        nfc = len(cf)
        faces = ff[None] + (np.arange(len(origins)) * len(cv))[:, None, None]
        wall = np.where((iz // 4) % 2 == 0, WALL_A, WALL_B)
        lit = rng.uniform(size=len(origins)) < 0.25
        fmat = np.where(cpane[None], np.where(lit, LIT, GLASS)[:, None], wall[:, None])
        m.add(wv, faces, fmat.reshape(-1))
        assert fmat.shape == (len(origins), nfc)
        # building bodies behind the facades (roof slabs + cornices)
        x_b0, x_b1 = sorted([x_f, x_f + side * 10.0])
        m.boxes([[x_b0, 0.15 + n_f * ch, Z0]], [[x_b1, 0.15 + n_f * ch + 0.4, Z1]], ROOFM, n=(4, 1, 36))
        x_c0, x_c1 = sorted([x_f, x_f - side * 0.35])
        m.boxes([[x_c0, 0.15 + n_f * ch - 0.3, Z0], [x_c0, 0.15 + ch - 0.2, Z0]],
                [[x_c1, 0.15 + n_f * ch, Z1], [x_c1, 0.15 + ch, Z1]], DARK, n=(1, 1, 36))
        # awnings over the ground floor, every other cell
        za = Z0 + cw * (np.arange(0, n_c, 2) + 0.5) if side < 0 else Z1 - cw * (np.arange(0, n_c, 2) + 0.5)
        xa0, xa1 = sorted([x_f, x_f - side * 1.4])
        m.boxes(np.stack([np.full(za.shape, xa0), np.full(za.shape, 2.7), za - 1.0], 1),
                np.stack([np.full(za.shape, xa1), np.full(za.shape, 2.78), za + 1.0], 1), AWN)
        # café tables on the sidewalk
        zt = np.linspace(Z0 + 3, Z1 - 3, 14) + rng.uniform(-0.5, 0.5, 14)
        xt = side * (W - 1.0)
        m.instances(_cylinder_template(16, 1), np.stack([np.full(14, xt), np.full(14, 0.15), zt], 1),
                    (0.03, 0.7, 0.03), DARK)
        m.instances(_cylinder_template(20, 1), np.stack([np.full(14, xt), np.full(14, 0.85), zt], 1),
                    (0.35, 0.03, 0.35), TABLE)
    # street lights on both sidewalks: poles + arms + emissive heads (icosphere, 80 tris)
    zl = np.arange(Z0 + 2.0, Z1 - 1.0, 3.2)
    heads = []
    for side in (-1.0, 1.0):
        xp = side * (W - WALK_W + 0.3)
        zz = zl + (1.6 if side > 0 else 0.0)
        zz = zz[zz < Z1 - 1.0]
        m.instances(_cylinder_template(12, 4), np.stack([np.full(zz.shape, xp), np.full(zz.shape, 0.15), zz], 1),
                    (0.06, 3.9, 0.06), DARK)
        heads.append(np.stack([np.full(zz.shape, xp - side * 0.3), np.full(zz.shape, 3.85), zz], 1))
        x0, x1 = sorted([xp, xp - side * 0.35])
        m.boxes(np.stack([np.full(zz.shape, x0), np.full(zz.shape, 4.0), zz - 0.02], 1),
                np.stack([np.full(zz.shape, x1), np.full(zz.shape, 4.04), zz + 0.02], 1), DARK)
    heads = np.concatenate(heads)
    n_h = len(heads)
    head_rad = _bulb_colours(rng, n_h, (320.0, 230.0, 120.0), spread=0.15)
    base = len(mats)
    for i in range(n_h):
        mats.append(Material((0.9, 0.9, 0.9), emission=tuple(head_rad[i]), name=f"streetlight{i}"))
    m.instances(_icosphere_template(1), heads, 0.16, base + np.arange(n_h))
    # festoon strings across the street: 8 strings x 12 bulbs
    n_s, n_b = 8, 12
    zs = np.linspace(Z0 + 8.0, Z1 - 8.0, n_s)
    s = np.linspace(0.0, 1.0, n_b + 2)[1:-1]
    fx = -W + 2 * W * s
    fy = 5.2 - 0.6 * 4 * s * (1 - s)
    FX, FY, FZ = np.tile(fx, n_s), np.tile(fy, n_s), np.repeat(zs, n_b)
    nf = len(FX)
    m.boxes(np.stack([np.full(n_s, -W), np.full(n_s, 5.25), zs - 0.01], 1),
            np.stack([np.full(n_s, W), np.full(n_s, 5.27), zs + 0.01], 1), DARK)
    frad = _bulb_colours(rng, nf, (150.0, 110.0, 55.0))
    base = len(mats)
    for i in range(nf):
        mats.append(Material((0.9, 0.9, 0.9), emission=tuple(frad[i]), name=f"festoon{i}"))
    m.instances(_icosphere_template(0), np.stack([FX, FY, FZ], 1), 0.05, base + np.arange(nf))
    v, f, fm = m.arrays()
    sky = Environment(zenith=(0.05, 0.08, 0.20), horizon=(0.45, 0.30, 0.20), ground=(0.03, 0.03, 0.03))
    # weak low evening sun (sunlit facade ~0.3)
    sun = Sun((-0.55, 0.18, 0.35), (3000.0, 1800.0, 900.0), angular_radius_deg=0.5)
    return make_scene(v, f, fm, mats,
                      CameraSpec(origin=(-1.2, 1.7, Z0 + 3.0), target=(0.5, 2.6, 10.0), vfov_deg=55.0),
                      sun=sun, env=sky, name="bistro_exterior_proxy", label="Bistro-like street (proxy)",
                      exposure=1.0)


PROXIES = {
    "sponza_proxy": sponza_proxy,
    "bistro_interior_proxy": bistro_interior_proxy,
    "bistro_exterior_proxy": bistro_exterior_proxy,
}
