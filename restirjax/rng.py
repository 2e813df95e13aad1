"""Deterministic random numbers: named streams with declared index ranges, keyed by (seed, frame, stage).

Every random number the renderer draws comes from a **stream** declared once below: a ``Stream(name,
stage, offset, capacity)``.  Draw ``i`` of a stream uses the key

* ``stage_key(seed, frame, stage)`` itself for a *direct* stream (``offset=None``, one draw), or
* ``fold_in(stage_key(seed, frame, stage), offset + i)`` for ``0 <= i < capacity``.

The index ranges ``[offset, offset + capacity)`` of the streams of one stage are pairwise disjoint
(checked when this module is imported, ``check_disjoint``), so no two draws ever share a key: changing
one stream never shifts another's numbers, and the same seed + frame gives the same numbers bit for
bit.  ``key(stream, seed, frame, i, bound=...)`` is the one way to get a key; it refuses (at trace time,
on the host) a static index outside the capacity, and for a traced index (a loop counter) it needs the
loop's static ``bound`` (the index is then in ``[0, bound)``) and refuses a bound above the capacity.
Other modules never derive keys themselves (no ``fold_in`` / ``split`` / ``jax.random.key`` outside
this module); they only draw from keys that ``key`` returns.

``record_streams()`` is a context manager that logs every (stream, index range) requested while a
function is traced (``jax.eval_shape`` / ``jax.make_jaxpr``): tests/test_rng.py uses it to show that
one frame of every variant draws only declared streams and only distinct keys.

Capacities the configuration caps its knobs at (``restir/config.py``): ``RESTIR_LOCAL.capacity``,
``RESTIR_ENV.capacity``, ``RESTIR_BRDF.capacity``, ``RESTIR_INFINITE.capacity`` (candidate counts),
``PREPASS_LOCAL.capacity`` (``k_pre``), ``RESTIR_SPATIAL_PASS.capacity`` (spatial iterations); all
candidate streams have ``CANDIDATE_CAPACITY`` = 1000 draws.
"""
from __future__ import annotations

import contextlib
import dataclasses
from typing import Iterable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# Stage ids (never renumber: they are part of every cached reference's key).
CAMERA = 0  # 2 per pixel: sub-pixel jitter (box filter)
NEE = 1  # 3 per pixel: light selection, uv on the light
BSDF = 2  # 3 per pixel: direction, lobe choice
RESTIR_TILES = 3  # tile_count * tile_size presampled lights
RESTIR_INITIAL = 4  # per candidate stream: fold_in(candidate index) -> (N, 3..4)
RESTIR_TEMPORAL = 5  # 9 tries x 2 offsets + 1 selection
RESTIR_SPATIAL = 6  # per iteration: start index + per neighbour 1 selection
RESTIR_POOL = 8  # pool reads: slot choice + selection, 2 x k_max per pixel
RESTIR_PREPASS = 9  # pool pre-pass: candidate streams as RESTIR_INITIAL, at the Bayer phase's writers
RESTIR_POOL_INSERT = 10  # Bitterli RIS at insert: 2 selections per writer
VISCACHE = 11  # visibility cache: one trace decision per query, per (cache stage, path vertex)
# The path tracer ``pt`` (pathtracing.md §1.5; 14-15 are unassigned, 21-23 reserved for RESTIR_PT, BDPT_LIGHT,
# BDPT_CONNECT): per path vertex j >= 2 (vertex 1 draws NEE / BSDF as vanilla)
PT_NEE = 16  # 3 per pixel per vertex: light selection, uv on the light
PT_BSDF = 17  # 3 per pixel per vertex: BSDF direction, lobe choice
PT_RR = 18  # 1 per pixel per vertex (j >= 1): Russian roulette
PT_CELL = 19  # pt.di_secondary = pool: 3 per pixel per vertex j >= 2 (level dither, lookup jitter)
PT_DI = 20  # pt.di_secondary = ris | pool: 4 per pixel per (vertex j >= 2, candidate)
PT_CV = 13  # pt.cv.mode = rad: 1 per pixel per vertex j >= 2 (the control variate's continuation B)
PT_POOL = 12  # pt.di_secondary = pool: slot choice + selection, 2 x max_k_pool_secondary per pixel per vertex
BDPT_LIGHT = 22  # bdpt: the light subpaths (one per pixel): y_0 (6 per pixel), then 3 per light vertex y_i
RESTIR_PT = 21  # restir_pt: candidate selection, temporal / spatial selections, neighbour offsets
RPT_PATHS = 14  # restir_pt: a path's numbers, per lane from (src_frame, src_pix, vertex j, kind) (frame key 0)

STAGES = {"CAMERA": CAMERA, "NEE": NEE, "BSDF": BSDF, "RESTIR_TILES": RESTIR_TILES, "RESTIR_INITIAL": RESTIR_INITIAL,
          "RESTIR_TEMPORAL": RESTIR_TEMPORAL, "RESTIR_SPATIAL": RESTIR_SPATIAL, "RESTIR_POOL": RESTIR_POOL,
          "RESTIR_PREPASS": RESTIR_PREPASS, "RESTIR_POOL_INSERT": RESTIR_POOL_INSERT,
          "VISCACHE": VISCACHE, "PT_NEE": PT_NEE, "PT_BSDF": PT_BSDF, "PT_RR": PT_RR,
          "PT_DI": PT_DI, "PT_CELL": PT_CELL, "PT_POOL": PT_POOL, "PT_CV": PT_CV,
          "BDPT_LIGHT": BDPT_LIGHT, "RESTIR_PT": RESTIR_PT, "RPT_PATHS": RPT_PATHS}

_FOLD_MAX = 2**32  # fold_in data is a uint32


class StreamError(ValueError):
    """A stream declaration overlaps another, or a draw index / loop bound exceeds its capacity."""


@dataclasses.dataclass(frozen=True)
class Stream:
    """One declared random stream: draws ``i < capacity`` at ``fold_in(stage key, offset + i)``.

    ``offset=None``: a direct stream, whose one draw is the stage key itself (capacity 1).
    ``draws``: what each key draws (documentation).
    """

    name: str
    stage: int
    offset: int | None
    capacity: int = 1
    draws: str = ""

    def __post_init__(self):
        if self.offset is None:
            if self.capacity != 1:
                raise StreamError(f"rng stream {self.name}: a direct stream (offset=None) has capacity 1")
        elif not (0 <= self.offset and self.capacity >= 1 and self.offset + self.capacity <= _FOLD_MAX):
            raise StreamError(f"rng stream {self.name}: offset {self.offset} / capacity {self.capacity} outside "
                              f"the uint32 fold_in range")

    @property
    def direct(self) -> bool:
        return self.offset is None

    @property
    def indices(self) -> range | None:
        """The fold_in data range it owns (None for a direct stream: the stage key itself)."""
        return None if self.offset is None else range(self.offset, self.offset + self.capacity)


STREAMS: dict[str, Stream] = {}


def declare(name: str, stage: int, offset: int | None, capacity: int = 1, draws: str = "") -> Stream:
    """Declare (once) and register a stream; an overlap with a declared stream of its stage raises."""
    if name in STREAMS:
        raise StreamError(f"rng stream {name!r} is declared twice")
    s = Stream(name, stage, offset, capacity, draws)
    check_disjoint(list(STREAMS.values()) + [s])
    STREAMS[name] = s
    return s


def overlaps(streams: Iterable[Stream]) -> list[tuple[Stream, Stream]]:
    """Pairs of streams of one stage whose keys could coincide: overlapping ``[offset, offset +
    capacity)`` ranges, or two direct streams (both the stage key itself)."""
    by_stage: dict[int, list[Stream]] = {}
    for s in streams:
        by_stage.setdefault(s.stage, []).append(s)
    out = []
    for ss in by_stage.values():
        for a_i, a in enumerate(ss):
            for b in ss[a_i + 1:]:
                if a.direct or b.direct:
                    if a.direct and b.direct:
                        out.append((a, b))
                elif a.offset < b.offset + b.capacity and b.offset < a.offset + a.capacity:
                    out.append((a, b))
    return out


def check_disjoint(streams: Iterable[Stream]) -> None:
    """Raise ``StreamError`` naming every pair of ``streams`` that could share a key."""
    bad = overlaps(streams)
    if bad:
        raise StreamError("overlapping rng streams: " + "; ".join(
            f"{a.name} {a.indices or 'direct'} and {b.name} {b.indices or 'direct'} (stage {a.stage})" for a, b in bad))


# ---- The declared streams (the only ones the renderer draws) -------------------------------------
CANDIDATE_CAPACITY = 1000  # draws per candidate stream (the knob ranges are capped at it)

CAMERA_JITTER = declare("camera.jitter", CAMERA, None, draws="(N, 2): sub-pixel jitter")
NEE_SAMPLE = declare("vanilla.nee", NEE, None, draws="(N, 3): light selection, uv on the light")
BSDF_SAMPLE = declare("vanilla.bsdf", BSDF, None, draws="(N, 3): BSDF direction, lobe choice")
RESTIR_TILE_FILL = declare("restir.tiles.fill", RESTIR_TILES, None, draws="(tile_count * tile_size,): tile lights")


class CandidateStreams(NamedTuple):
    """The streams of one initial-sampling pass (``restir/initial.py``)."""

    local: Stream  # (N, 4) per local candidate: light/slot choice, uv, selection
    env: Stream  # (N, 3) per environment candidate: uv, selection
    brdf: Stream  # (N, 4) per BRDF candidate: direction (3), selection
    infinite: Stream  # (N, 3) per sun candidate: uv, selection
    merge: Stream  # (N,) merge of the local/env/BRDF and sun reservoirs
    tile_choice: Stream  # (screen tiles,) the presampled light tile of each 16x16 block


def _candidate_streams(prefix: str, stage: int) -> CandidateStreams:
    c = CANDIDATE_CAPACITY
    return CandidateStreams(
        local=declare(f"{prefix}.local", stage, 0, c, "(N, 4): light choice, uv, selection"),
        env=declare(f"{prefix}.env", stage, 1000, c, "(N, 3): uv, selection"),
        brdf=declare(f"{prefix}.brdf", stage, 2000, c, "(N, 4): direction, selection"),
        infinite=declare(f"{prefix}.infinite", stage, 3000, c, "(N, 3): uv, selection"),
        merge=declare(f"{prefix}.merge", stage, 4000, 1, "(N,): merge with the sun partition"),
        tile_choice=declare(f"{prefix}.tile_choice", stage, 9999, 1, "(screen tiles,): tile per 16x16 block"),
    )


INITIAL_STREAMS = _candidate_streams("restir.initial", RESTIR_INITIAL)
PREPASS_STREAMS = _candidate_streams("restir.prepass", RESTIR_PREPASS)  # tile_choice: unused (no tiles)
CANDIDATE_STREAMS = {RESTIR_INITIAL: INITIAL_STREAMS, RESTIR_PREPASS: PREPASS_STREAMS}
RESTIR_LOCAL, RESTIR_ENV, RESTIR_BRDF, RESTIR_INFINITE, RESTIR_MERGE, RESTIR_TILE_CHOICE = INITIAL_STREAMS
PREPASS_LOCAL, PREPASS_ENV, PREPASS_BRDF, PREPASS_INFINITE, PREPASS_MERGE, PREPASS_TILE_CHOICE = PREPASS_STREAMS

RESTIR_TEMPORAL_TRIES = declare("restir.temporal.tries", RESTIR_TEMPORAL, None, draws="(9, N, 2): try offsets")
RESTIR_TEMPORAL_SELECT = declare("restir.temporal.select", RESTIR_TEMPORAL, 1, 1, "(N,): temporal selection")
RESTIR_SPATIAL_PASS = declare("restir.spatial.pass", RESTIR_SPATIAL, 0, 16,
                              "(kmax + 2, N) per spatial iteration: start offset, centre and neighbour selections")
RESTIR_POOL_READ = declare("restir.pool.read", RESTIR_POOL, None, draws="(2, k_max, N): slot choice, selection")
RESTIR_POOL_RIS = declare("restir.pool.insert_ris", RESTIR_POOL_INSERT, None, draws="(2, N): RIS at insert")
VISCACHE_TRACE = declare("viscache.trace", VISCACHE, 0, 4 * 64,
                         "(Q,) per (cache stage s, vertex k) at index 64 s + k: the query's trace decision")
PT_MAX_VERTICES = 66  # path vertices j < 66 (pt.max_bounces <= 64: NEE at j <= 65)
PT_NEE_SAMPLE = declare("pt.nee", PT_NEE, 0, PT_MAX_VERTICES,
                        "(N, 3) per path vertex j >= 2 at index j: light selection, uv on the light")
PT_BSDF_SAMPLE = declare("pt.bsdf", PT_BSDF, 0, PT_MAX_VERTICES,
                         "(N, 3) per path vertex j >= 2 at index j: BSDF direction, lobe choice")
PT_RR_DRAW = declare("pt.rr", PT_RR, 0, PT_MAX_VERTICES, "(N,) per path vertex j >= 1 at index j: Russian roulette")
PT_DI_CANDIDATES = 32  # most RIS candidates per secondary vertex (pt.max_local_secondary <= this)
PT_DI_SAMPLE = declare("pt.di", PT_DI, 0, PT_MAX_VERTICES * PT_DI_CANDIDATES,
                       "(N, 4) per (path vertex j >= 2, candidate i) at index j * 32 + i: light choice, uv, selection")
PT_CELL_DRAW = declare("pt.cell", PT_CELL, 0, PT_MAX_VERTICES,
                       "(N, 3) per path vertex j >= 2 at index j: level dither, tangent-plane lookup jitter (u, v)")
PT_CV_DRAW = declare("pt.cv", PT_CV, 0, PT_MAX_VERTICES,
                     "(N,) per path vertex j >= 2 at index j: the radiance control variate's continuation B < q")
PT_POOL_READ = declare("pt.pool.read", PT_POOL, 0, PT_MAX_VERTICES,
                       "a key per path vertex j >= 2 at index j: (2, max_k_pool_secondary, N) slot choice, selection")

BDPT_LIGHT_SAMPLE = declare("bdpt.light", BDPT_LIGHT, 0, PT_MAX_VERTICES,
                            "(N, 6) at index 0: light choice, uv on the light, first direction (2), emitting side; "
                            "(N, 3) per light vertex y_i, i >= 1, at index i: BSDF direction, lobe choice")
BDPT_LIGHT_RR = declare("bdpt.light_rr", BDPT_LIGHT, PT_MAX_VERTICES, PT_MAX_VERTICES,
                        "(N,) per light vertex y_i, i >= 1, at index i: Russian roulette on its continuation")
BDPT_LVC_K_MAX = 16  # most light-vertex-cache entries a camera vertex resamples (bdpt.k_lvc <= this)
BDPT_LVC = declare("bdpt.lvc", BDPT_LIGHT, 2 * PT_MAX_VERTICES, PT_MAX_VERTICES * BDPT_LVC_K_MAX,
                   "(N, 2) per (camera vertex x_j, draw i) at index j * 16 + i: the cache entry, the selection")

RPT_PATH = declare("restir_pt.path", RPT_PATHS, None,
                   draws="one key at frame 0, folded per lane with (src_frame, src_pix, 2 j + kind): (3,) uniforms of "
                         "path vertex j (kind 0: BSDF sample, 1: NEE sample); a path sampled at any pixel and frame can "
                         "be replayed")
RPT_SELECT = declare("restir_pt.select", RESTIR_PT, 0, PT_MAX_VERTICES,
                     "(N, 2) per path vertex j >= 2 at index j: selection of its NEE and BSDF-emission candidates")
RPT_TEMPORAL = declare("restir_pt.temporal", RESTIR_PT, 100, 1, "(N, 2): temporal selections (current, previous)")
RPT_NEIGHBOURS = declare("restir_pt.neighbours", RESTIR_PT, 101, 1,
                         "(max_neighbours, N, 2): spatial neighbour offsets (radius, angle)")
RPT_SPATIAL = declare("restir_pt.spatial", RESTIR_PT, 102, 1, "(max_neighbours + 1, N): spatial selections")
RPT_CELL = declare("restir_pt.cell", RESTIR_PT, 103, 1,
                   "(max_neighbours + 1, N, 3): world-space neighbours: slot choice of neighbour i at [i, :, 0], the "
                   "pixel's cell jitter at [max_neighbours]")
RPT_SUFFIX_MAX = 8  # most suffix reservoirs a secondary vertex gathers (restir_pt.k_suffix <= this)
RPT_SUFFIX_CELL = declare("restir_pt.suffix_cell", RESTIR_PT, 104, 1,
                          "(RPT_SUFFIX_MAX + 1, N, 3): suffix reuse's neighbours at x_2: slot choice of neighbour i "
                          "at [i, :, 0], the secondary vertex's cell jitter at [RPT_SUFFIX_MAX]")
RPT_SUFFIX_SELECT = declare("restir_pt.suffix_select", RESTIR_PT, 105, 1,
                            "(RPT_SUFFIX_MAX + 1, N): suffix reuse's selections (neighbour i at [i], the pixel's "
                            "own suffix at [RPT_SUFFIX_MAX])")


# ---- Keys ----------------------------------------------------------------------------------------
class StreamLog:
    """What ``record_streams`` saw: ``uses`` [(stream, static index or None, bound or None)] and
    ``raw`` (stage ids requested through ``stage_key`` directly, i.e. outside any declared stream)."""

    def __init__(self):
        self.uses: list[tuple[Stream, int | None, int | None]] = []
        self.raw: list[int] = []

    def streams(self) -> set[str]:
        return {s.name for s, _, _ in self.uses}

    def draws(self) -> set[tuple[str, int]]:
        """Every (stream name, draw index) the traced code may request (traced indices: ``range(bound)``)."""
        out = set()
        for s, i, bound in self.uses:
            for j in ([i] if i is not None else range(bound)):
                out.add((s.name, j))
        return out


_RECORDERS: list[StreamLog] = []


@contextlib.contextmanager
def record_streams():
    """Log every stream key requested while the body runs (trace a function inside it)."""
    log = StreamLog()
    _RECORDERS.append(log)
    try:
        yield log
    finally:
        _RECORDERS.remove(log)


def _stage_key(seed, frame, stage: int):
    k = jax.random.key(jnp.asarray(seed, jnp.uint32))
    return jax.random.fold_in(jax.random.fold_in(k, jnp.asarray(frame, jnp.uint32)), stage)


def stage_key(seed, frame, stage: int):
    """The raw key of (seed, frame, stage).  Renderer code draws through ``key(stream, ...)`` instead;
    a direct call is logged as undeclared by ``record_streams``."""
    for log in _RECORDERS:
        log.raw.append(int(stage))
    return _stage_key(seed, frame, stage)


def _is_static(i) -> bool:
    return isinstance(i, (int, np.integer)) and not isinstance(i, bool)


def key(stream: Stream, seed, frame, i=0, *, bound: int | None = None):
    """The key of draw ``i`` of ``stream`` at (seed, frame).

    ``i``: a Python int (checked: ``0 <= i < stream.capacity``), or a traced int32 (a loop counter),
    which needs the loop's static ``bound``: the caller guarantees ``0 <= i < bound``, and
    ``bound <= stream.capacity`` is checked here.  Raises ``StreamError`` at trace time otherwise.
    """
    if stream.name not in STREAMS or STREAMS[stream.name] != stream:
        raise StreamError(f"rng stream {stream.name!r} is not declared in restirjax.rng")
    if _is_static(i):
        i = int(i)
        if not 0 <= i < stream.capacity:
            raise StreamError(f"rng stream {stream.name}: draw {i} outside its declared capacity {stream.capacity}")
        if bound is not None and not i < bound:
            raise StreamError(f"rng stream {stream.name}: draw {i} outside its bound {bound}")
        rec_i, rec_bound = i, None
    else:
        if bound is None:
            raise StreamError(f"rng stream {stream.name}: a traced draw index needs a static bound")
        if not _is_static(bound):
            raise StreamError(f"rng stream {stream.name}: bound {bound!r} must be a static int")
        if not 0 <= int(bound) <= stream.capacity:
            raise StreamError(f"rng stream {stream.name}: {int(bound)} draws exceed its declared capacity "
                              f"{stream.capacity}")
        rec_i, rec_bound = None, int(bound)
    for log in _RECORDERS:
        log.uses.append((stream, rec_i, rec_bound))
    k = _stage_key(seed, frame, stream.stage)
    if stream.direct:
        if rec_i != 0:
            raise StreamError(f"rng stream {stream.name} is direct: its only draw is 0")
        return k
    return jax.random.fold_in(k, i if stream.offset == 0 else stream.offset + i)


def uniform(stream: Stream, seed, frame, shape, i=0, *, bound: int | None = None) -> jax.Array:
    """Uniform float32 in [0, 1) of ``shape`` from draw ``i`` of ``stream`` (see ``key``; inside ``lanes``: the
    rows of the lanes' pixels)."""
    return uniform_key(key(stream, seed, frame, i, bound=bound), shape)


_LANES: list = []  # the active ``lanes`` contexts (innermost last): (pixel of each lane, pixel count)


@contextlib.contextmanager
def lanes(pix, n_pixels: int):
    """Draws made while the body traces are per-pixel tables gathered at ``pix``: a ``uniform`` of shape
    (len(pix), ...) draws the (n_pixels, ...) table an uncompacted wavefront draws and takes rows ``pix`` of it,
    so lanes that a compaction permuted (pt.compact) see their own pixels' numbers, bit for bit.  A draw whose
    lane axis is not len(pix) long is refused (a per-lane draw would silently be indexed by lane)."""
    _LANES.append((pix, int(n_pixels)))
    try:
        yield
    finally:
        _LANES.pop()


def lane_uniform(stream: Stream, seed, frames, pixels, index, n: int) -> jax.Array:
    """(N, n) uniforms keyed per lane by (frame, pixel, index) instead of drawn as one per-frame table: lane i's row
    is a function of (seed, ``frames[i]``, ``pixels[i]``, ``index[i]``) alone (``index`` may be a scalar), so a
    lane can regenerate the numbers another pixel drew in an earlier frame (restir_pt's random replay).  The stream
    must be direct; its key is taken at frame 0 and the frame is folded per lane."""
    if not stream.direct:
        raise StreamError(f"rng stream {stream.name}: lane_uniform needs a direct stream")
    k0 = key(stream, seed, 0)
    frames = jnp.asarray(frames).astype(jnp.uint32)
    pixels = jnp.asarray(pixels).astype(jnp.uint32)
    idx = jnp.broadcast_to(jnp.asarray(index).astype(jnp.uint32), pixels.shape)

    def one(f, p, i):
        return jax.random.uniform(jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(k0, f), p), i), (n,),
                                  dtype=jnp.float32)
    return jax.vmap(one)(frames, pixels, idx)


def uniform_key(k, shape, lane_axis: int = 0) -> jax.Array:
    """``jax.random.uniform(k, shape)`` in [0, 1), float32; inside ``lanes`` the table is the pixels' (axis
    ``lane_axis`` of ``shape`` runs over the lanes)."""
    if not _LANES:
        return jax.random.uniform(k, shape, dtype=jnp.float32)
    pix, n = _LANES[-1]
    shape = tuple(shape)
    if shape[lane_axis] != pix.shape[0]:
        raise ValueError(f"rng draw of shape {shape} inside rng.lanes over {pix.shape[0]} lanes: axis {lane_axis} "
                         f"must run over the lanes")
    full = shape[:lane_axis] + (n,) + shape[lane_axis + 1:]
    return jnp.take(jax.random.uniform(k, full, dtype=jnp.float32), pix, axis=lane_axis)


__all__ = ["CANDIDATE_CAPACITY", "CANDIDATE_STREAMS", "CandidateStreams", "STREAMS", "Stream", "StreamError",
           "StreamLog", "check_disjoint", "declare", "key", "lane_uniform", "lanes", "overlaps", "record_streams", "stage_key", "uniform",
           "uniform_key"] + \
    [n for n, v in list(globals().items()) if isinstance(v, Stream)] + list(STAGES)
