"""The built-in Cornell boxes: the four of the matrix and ``cornell_glossy`` (Cornell Program of Computer Graphics measured data, millimetres).

Geometry and the camera are the published measured numbers, written here so that nothing is read at
run time.  Colours are Mitsuba 3's RGB set.  Every quad becomes two triangles whose right-hand winding
normal points into the room (walls, floor, ceiling), out of the blocks, and down for ceiling lights.

Camera: (278, 273, -800) looking +z, up +y, vertical fov 39.3077 deg (square film).  With
``right = forward x up = -x`` the red wall (x ~ 550) lies on the image's left.

All five scenes emit the same total power (per RGB channel) as ``cornell_1al``:
``pi * A * L`` for the measured 130 x 105 mm light quad with L = (18.387, 13.9873, 6.75357).
"""
from __future__ import annotations

import numpy as np

from .scene import CameraSpec, Material, Scene, make_scene

# --- measured data (mm) ----------------------------------------------------------------------------
_FLOOR = [(552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)]
_CEILING = [(556.0, 548.8, 0.0), (556.0, 548.8, 559.2), (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)]
_BACK = [(549.6, 0.0, 559.2), (0.0, 0.0, 559.2), (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)]
_RIGHT_GREEN = [(0.0, 0.0, 559.2), (0.0, 0.0, 0.0), (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)]
_LEFT_RED = [(552.8, 0.0, 0.0), (549.6, 0.0, 559.2), (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)]
_SHORT_BLOCK = [
    [(130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)],
    [(290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)],
    [(130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)],
    [(82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)],
    [(240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)],
]
_TALL_BLOCK = [
    [(423.0, 330.0, 247.0), (265.0, 330.0, 296.0), (314.0, 330.0, 456.0), (472.0, 330.0, 406.0)],
    [(423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)],
    [(472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)],
    [(314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)],
    [(265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)],
]
# Measured light quad x in [213, 343], z in [227, 332]; lowered 0.5 mm below the ceiling (Mitsuba).
LIGHT_Y = 548.3
LIGHT_X = (213.0, 343.0)
LIGHT_Z = (227.0, 332.0)
LIGHT_AREA = (LIGHT_X[1] - LIGHT_X[0]) * (LIGHT_Z[1] - LIGHT_Z[0])  # 13650 mm^2
LIGHT_RADIANCE = np.array([18.387, 13.9873, 6.75357])
ROOM_CENTER = np.array([278.0, 274.4, 279.6])

WHITE = (0.885809, 0.698859, 0.666422)
RED = (0.570068, 0.0430135, 0.0443706)
GREEN = (0.105421, 0.37798, 0.076425)
LIGHT_SURFACE = (0.78, 0.78, 0.78)

CAMERA = CameraSpec(origin=(278.0, 273.0, -800.0), direction=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0),
                    vfov_deg=39.3077)

# materials indices used below
_M_WHITE, _M_RED, _M_GREEN = 0, 1, 2


def total_power_rgb() -> np.ndarray:
    """Per-channel power pi*A*L of the measured light (mm^2 * radiance)."""
    return np.pi * LIGHT_AREA * LIGHT_RADIANCE


def _quad_tris(quad, facing) -> np.ndarray:
    """Split a quad into two triangles (2, 3, 3) whose normals have a positive dot with ``facing``.

    ``facing`` is a direction (3,) or a callable mapping the quad centroid to the desired direction.
    """
    q = np.asarray(quad, np.float64)
    tris = np.stack([q[[0, 1, 2]], q[[0, 2, 3]]])
    n = np.cross(q[2] - q[0], q[3] - q[1])  # quad normal of the (0,1,2,3) loop
    want = facing(q.mean(0)) if callable(facing) else np.asarray(facing, np.float64)
    if np.dot(n, want) < 0:
        tris = tris[:, [0, 2, 1]]
    return tris


def _room_and_blocks(floor_mat=_M_WHITE, tall_mat=_M_WHITE):
    """Triangles (T, 3, 3) and material ids (T,) of walls, floor, ceiling and the two blocks."""
    inward = lambda c: ROOM_CENTER - c  # noqa: E731
    tris, mats = [], []
    for quad, mat in ((_FLOOR, floor_mat), (_CEILING, _M_WHITE), (_BACK, _M_WHITE),
                      (_RIGHT_GREEN, _M_GREEN), (_LEFT_RED, _M_RED)):
        tris.append(_quad_tris(quad, inward))
        mats += [mat, mat]
    for block, mat in ((_SHORT_BLOCK, _M_WHITE), (_TALL_BLOCK, tall_mat)):
        pts = np.asarray(block, np.float64).reshape(-1, 3)
        centre = 0.5 * (pts.min(0) + pts.max(0))
        for quad in block:
            tris.append(_quad_tris(quad, lambda c, centre=centre: c - centre))
            mats += [mat, mat]
    return np.concatenate(tris), mats


def _ceiling_quad(cx, cz, sx, sz, y=LIGHT_Y):
    x0, x1, z0, z1 = cx - sx / 2, cx + sx / 2, cz - sz / 2, cz + sz / 2
    return [(x0, y, z0), (x1, y, z0), (x1, y, z1), (x0, y, z1)]


def _build(name, label, light_quads=(), point_lights=(), extra_materials=(), floor_mat=_M_WHITE, tall_mat=_M_WHITE):
    """``light_quads``: sequence of (quad, radiance) emitting downward (-y).  ``extra_materials`` come after
    white, red, green (ids 3, 4, ...), for ``floor_mat`` / ``tall_mat``; the lights' materials after them."""
    tris, mats = _room_and_blocks(floor_mat, tall_mat)
    materials = [Material(WHITE, name="white"), Material(RED, name="red"), Material(GREEN, name="green")]
    materials += list(extra_materials)
    n_surf = len(materials)
    all_tris = [tris]
    for quad, rad in light_quads:
        materials.append(Material(LIGHT_SURFACE, emission=tuple(float(x) for x in rad),
                                  name=f"light{len(materials) - n_surf}"))
        all_tris.append(_quad_tris(quad, (0.0, -1.0, 0.0)))
        mats += [len(materials) - 1] * 2
    tv = np.concatenate(all_tris)
    verts = tv.reshape(-1, 3)
    faces = np.arange(len(verts)).reshape(-1, 3)
    return make_scene(verts, faces, np.asarray(mats), materials, CAMERA,
                      point_lights=[(tuple(p), tuple(i)) for p, i in point_lights],
                      name=name, label=label, exposure=1.0)


def cornell_1al() -> Scene:
    """The measured quad light (one-sided, emitting down)."""
    quad = _ceiling_quad(0.5 * sum(LIGHT_X), 0.5 * sum(LIGHT_Z), LIGHT_X[1] - LIGHT_X[0],
                         LIGHT_Z[1] - LIGHT_Z[0])
    return _build("cornell_1al", "Cornell box, 1 area light", light_quads=[(quad, LIGHT_RADIANCE)])


def cornell_1pl() -> Scene:
    """One isotropic point light with the quad's power: 4*pi*I = pi*A*L."""
    intensity = LIGHT_RADIANCE * LIGHT_AREA / 4.0
    return _build("cornell_1pl", "Cornell box, 1 point light",
                  point_lights=[((278.0, 500.0, 279.5), intensity)])


# Three 60 x 60 mm ceiling quads, warm / neutral / cool.  The tints sum to (3, 3, 3) per channel, so
# with equal areas sum_k A_k L_k = A L exactly per channel.
_3AL_SIZE = 60.0
_3AL_CENTRES = ((150.0, 150.0), (278.0, 410.0), (410.0, 170.0))
_3AL_TINTS = np.array([[1.35, 1.0, 0.6], [1.0, 1.0, 1.0], [0.65, 1.0, 1.4]])


def _3al_quads():
    scale = LIGHT_AREA / (3 * _3AL_SIZE**2)
    return [(_ceiling_quad(cx, cz, _3AL_SIZE, _3AL_SIZE), LIGHT_RADIANCE * scale * t)
            for (cx, cz), t in zip(_3AL_CENTRES, _3AL_TINTS)]


def cornell_3al() -> Scene:
    return _build("cornell_3al", "Cornell box, 3 area lights", light_quads=_3al_quads())


# cornell_glossy (pathtracing.md §6): cornell_3al with a GGX floor (specular weight s = 0.8, alpha = 0.1, the
# white diffuse albedo under the remaining 1 - s) and a pure-GGX tall block (s = 1, alpha = 0.3); the GGX
# lobe is restirjax.bsdf's (Smith G, Schlick F with F0 = 0.04, untinted).  The one built-in with
# ``has_glossy``: roughness-dependent rules (level rules, reconnection criteria) have something to act on.
GLOSSY_FLOOR = dict(specular=0.8, roughness=0.1)
GLOSSY_TALL = dict(specular=1.0, roughness=0.3)


def cornell_glossy() -> Scene:
    extra = [Material(WHITE, name="glossy_floor", **GLOSSY_FLOOR), Material(WHITE, name="glossy_tall", **GLOSSY_TALL)]
    return _build("cornell_glossy", "Cornell box, 3 area lights, glossy floor and tall block",
                  light_quads=_3al_quads(), extra_materials=extra, floor_mat=3, tall_mat=4)


def _32pl_lights():
    """4 x 8 grid under the ceiling; tints with per-channel mean 1 so the total power matches."""
    rng = np.random.default_rng(32)
    hue = rng.uniform(0.0, 1.0, 32)
    # a smooth colour wheel: three phase-shifted cosines in [0.35, 1.65]
    tints = 1.0 + 0.65 * np.cos(2 * np.pi * (hue[:, None] - np.array([0.0, 1 / 3, 2 / 3])[None]))
    tints /= tints.mean(0, keepdims=True)
    xs = np.linspace(90.0, 466.0, 4)
    zs = np.linspace(60.0, 500.0, 8)
    i_total = LIGHT_RADIANCE * LIGHT_AREA / 4.0
    lights = []
    k = 0
    for ix, x in enumerate(xs):
        for iz, z in enumerate(zs):
            y = 500.0 + 30.0 * ((ix + iz) % 2)  # alternate 500 / 530 mm
            lights.append(((x, y, z), i_total / 32.0 * tints[k]))
            k += 1
    return lights


def cornell_32pl() -> Scene:
    return _build("cornell_32pl", "Cornell box, 32 point lights", point_lights=_32pl_lights())


BUILTIN = {
    "cornell_1al": cornell_1al,
    "cornell_1pl": cornell_1pl,
    "cornell_3al": cornell_3al,
    "cornell_32pl": cornell_32pl,
    "cornell_glossy": cornell_glossy,
}
