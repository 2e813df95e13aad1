"""The knob registry: every user-facing knob declared once, as field metadata on the renderer's config types.

A *knob* is a value a user sets by name (``restir.spatial.radius=16`` on the ladder's command line).
Its declaration sits on the field of the renderer's own config type that it sets:

* ``RenderConfig`` (static, ``restirjax/render.py``): ``sampler``;
* ``RestirStatic`` (static: changing it recompiles, ``restirjax/restir/config.py``): switches, modes,
  capacities such as ``pool.slots_per_cell``;
* ``RestirParams`` (traced: a sweep never recompiles): counts, caps, radii, strengths;
* ``VisCacheStatic`` / ``VisCacheParams`` (``restirjax/viscache/config.py``): the visibility cache;
* ``PTStatic`` / ``PTParams`` (``restirjax/integrators/pt.py``): the path tracer (``pt.max_bounces`` static,
  ``pt.bounces`` and the roulette traced; b > pt.max_bounces is a ``KnobError`` naming both);
* ``BDPTStatic`` / ``BDPTParams`` (``restirjax/integrators/bdpt.py``): bidirectional path tracing
  (``bdpt.light_tracing`` and the cache ``bdpt.lvc`` static, ``bdpt.mis_beta``, ``bdpt.only_s``, the roulette
  ``bdpt.rr*`` and the cache's ``bdpt.k_lvc`` / ``lvc_share`` / ``lvc_footprint`` traced; bdpt
  also consumes ``pt.bounces`` /
  ``pt.max_bounces`` / ``pt.only_bounce``);
* ``RestirPTStatic`` / ``RestirPTParams`` (``restirjax/integrators/restir_pt.py``): ReSTIR PT (``restir_pt.shift``
  and the reuse switches static, neighbours / radius / m_cap / rc_* traced; also ``pt.bounces`` / ``pt.max_bounces``).

The declaration (``knob(...)``) holds the name, the type, the range (with power-of-two and cross-knob
bounds), which integrators consume it (and under which switch, e.g. ``pool.k_pre`` only with
``pool.prepass``), its per-preset default, and the capacity field a traced count raises.  The
ladder's schema, its validation, ``to_runtime``, the rows' effective values, table labels and the
parity tables are generated from these declarations; adding a knob is one declaration.

``configure(integrator, knobs, width, height, seed)`` is the one place a set of named knob values
becomes ``(RenderConfig, Params)``; it also returns the *effective* value of every knob the integrator
consumed, read back from the objects handed to the renderer (so a row can only record what rendered).
Knobs whose consumer is not implemented yet are declared in ``PENDING`` (their steps list themselves
as unavailable).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

RTXDI_PRESETS = ("rtxdi_falcor", "rtxdi_library")
POOL_VARIANTS = ("restir_2d", "restir_3d")
RESTIR_VARIANTS = RTXDI_PRESETS + POOL_VARIANTS
ALL_VARIANTS = ("vanilla",) + RESTIR_VARIANTS


class KnobError(ValueError):
    """A bad knob value or a knob the integrator does not consume; names the key and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r} is not allowed: {allowed}")


@dataclass(frozen=True)
class Knob:
    """One knob's declaration (see the module docstring)."""

    key: str  # the user-facing dotted name
    kind: str  # int | float | bool | choice | subset (a non-empty subset of ``choices``, as a tuple)
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple = ()
    pow2: bool = False  # integers only: a power of two (or 0 when ``lo`` is 0: "auto")
    inf_ok: bool = False  # floats only: +inf is allowed (``.inf`` in YAML: "never")
    used_by: tuple = ()  # integrators that consume it
    when: Callable | None = None  # (the owner's resolved static config) -> bool: consumed only under this switch
    when_params: Callable | None = None  # (the owner's traced params) -> bool: inert otherwise (left out of the
    #                                      effective values, so a sweep over it renders such a run once)
    when_doc: str = ""  # the switch, for messages ("pool.prepass=true")
    hi_field: str = ""  # a field of the resolved static config that bounds the value (cross-knob rule)
    capacity: str = ""  # a RestirStatic capacity field raised to hold the value (traced counts)
    clipped: bool = False  # the renderer clips a value above its capacity (direct API); configure raises it
    follows: str = ""  # unset: derived from this other knob's value, when that one is set ...
    follow_map: tuple = ()  # ... mapped through ((value, derived), ...) (identity otherwise)
    doc: str = ""
    rtxdi: str = ""  # the RTXDI / Falcor option it corresponds to (the parameter-parity table's row)
    # filled in by the registry: where the knob lives
    owner: str = ""  # "render" | "render_params" | "static" | "params" | "vc_static" | "vc_params" | "pt_static" | "pt_params" | "bdpt_static" | "bdpt_params" | "rpt_static" | "rpt_params" | "pending"
    field: str = ""
    traced: bool = False

    def allowed(self) -> str:
        if self.kind == "choice":
            return f"one of {list(self.choices)}"
        if self.kind == "subset":
            return f"a non-empty list of {list(self.choices)}"
        if self.kind == "bool":
            return "true or false"
        what = "an integer" if self.kind == "int" else "a number"
        if self.pow2:
            what = "0 (auto) or a power of two" if self.lo == 0 else "a power of two"
        hi = ".inf" if self.inf_ok and self.hi == math.inf else _num(self.hi)
        return f"{what} in [{_num(self.lo)}, {hi}]"

    def consumers(self) -> str:
        """Who consumes it, for messages: ``restir_2d, restir_3d (with pool.prepass=true)``."""
        s = ", ".join(self.used_by) if self.used_by else "no implemented integrator"
        return s + (f" (with {self.when_doc})" if self.when_doc else "")

    def check(self, value: Any, where: str = "") -> Any:
        """The value as a plain Python value of the knob's type, or ``KnobError``."""
        key = where + self.key
        if self.kind == "choice":
            if value not in self.choices:
                raise KnobError(key, value, self.allowed())
            return value
        if self.kind == "subset":
            items = value.replace("+", ",").split(",") if isinstance(value, str) else value
            try:
                items = [str(x).strip() for x in items]
            except TypeError:
                raise KnobError(key, value, self.allowed()) from None
            if not items or len(set(items)) != len(items) or any(x not in self.choices for x in items):
                raise KnobError(key, value, self.allowed())
            return tuple(c for c in self.choices if c in items)
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise KnobError(key, value, self.allowed())
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise KnobError(key, value, self.allowed())
        if math.isnan(float(value)) or (math.isinf(float(value)) and not (self.inf_ok and float(value) > 0)):
            raise KnobError(key, value, self.allowed())
        if self.kind == "int" and not float(value).is_integer():
            raise KnobError(key, value, self.allowed())
        if not (self.lo <= value <= self.hi):
            raise KnobError(key, value, self.allowed())
        if self.pow2 and not (self.lo == 0 and int(value) == 0) and (int(value) < 1 or int(value) & (int(value) - 1)):
            raise KnobError(key, value, self.allowed())
        return int(value) if self.kind == "int" else float(value)


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def knob(default: Any, key: str, kind: str, lo: float = -math.inf, hi: float = math.inf, *, presets=None, **kw):
    """A dataclass field whose metadata declares the knob ``key`` (``presets``: {integrator: default})."""
    k = Knob(key=key, kind=kind, lo=lo, hi=hi, **kw)
    return dataclasses.field(default=default, metadata={"knobs": (k,), "presets": dict(presets or {})})


def knobs(default: Any, *decls: Knob, presets=None):
    """A field that several knobs set (e.g. ``m_cap``: ``restir.m_cap`` for RTXDI, ``pool.m_cap`` for the pools)."""
    return dataclasses.field(default=default, metadata={"knobs": decls, "presets": dict(presets or {})})


def preset(default: Any, **presets):
    """A field that is not a knob but differs per preset (a static capacity, a preset's fixed mode)."""
    return dataclasses.field(default=default, metadata={"presets": presets})


def traced_fields(cls, values: dict, error, family: str) -> dict:
    """The fields of the traced params class ``cls`` by name, after checking that every key of ``values``
    is one of them (else ``error(family, sorted(unknown), allowed)``): the shared first step of the
    families' ``make_params`` / ``check_params``."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(fields)
    if unknown:
        raise error(family, sorted(unknown), f"known traced knobs: {sorted(fields)}")
    return fields


def checked_values(cls, values: dict, error, family: str, defaults: dict | None = None) -> dict:
    """Plain values of every field of the traced params class ``cls``: ``values[name]``, else ``defaults[name]``,
    else the field's declared default, each range-checked against its declaration (``error(key, value, allowed)``
    names the key); unknown keys are refused as in ``traced_fields``."""
    out = {}
    for name, f in traced_fields(cls, values, error, family).items():
        k = f.metadata["knobs"][0]
        v = values[name] if name in values else (defaults or {}).get(name, f.default)
        try:
            out[name] = k.check(v)
        except ValueError:
            raise error(k.key, v, k.allowed()) from None
    return out


def preset_values(cls, integrator: str) -> dict[str, Any]:
    """Every field of ``cls`` at the preset ``integrator``'s value (the field default where it has none)."""
    out = {}
    for f in dataclasses.fields(cls):
        out[f.name] = f.metadata.get("presets", {}).get(integrator, f.default)
    return out


# Declared knobs whose consumer is not implemented yet: the ladder accepts them in step files so such
# steps can list themselves as unavailable.  (``pt.bounces`` lives on ``PTParams`` since the path tracer.)
# Declared choices of a knob whose implementation is not there yet: a step variant that names one lists
# itself as unavailable (``ladder.steps``); anywhere else the value is refused with the allowed choices.
PENDING_CHOICES: dict[str, dict[str, str]] = {}

PENDING: tuple[Knob, ...] = ()

# ``pt`` with the pool at secondary vertices but vanilla DI at x_1 runs only restir_3d's pool fill
# (``rtxdi.pool_fill``): of restir_3d's knobs it consumes these (the fresh K-RIS of the writers, the pool's
# structure and the secondary reads' convention); with ``pt.di_primary`` a ReSTIR variant it consumes all of
# that variant's.
PT_POOL_FILL_KNOBS = ("main.sampler", "restir.presampled_tiles", "restir.candidates.local", "restir.candidates.infinite",
                      "restir.candidates.env", "restir.candidates.brdf", "pool.slots_per_cell", "pool.bayer_n",
                      "pool.read_convention", "pool.footprint_px")


def _collect() -> dict[str, Knob]:
    from .render import Params, RenderConfig
    from .restir.config import RestirParams, RestirStatic
    from .viscache.config import VisCacheParams, VisCacheStatic
    from .integrators.pt import PTParams, PTStatic
    from .integrators.bdpt import BDPTParams, BDPTStatic
    from .integrators.restir_pt import RestirPTParams, RestirPTStatic

    reg: dict[str, Knob] = {}
    for owner, cls in (("render", RenderConfig), ("render_params", Params), ("static", RestirStatic), ("params", RestirParams),
                       ("vc_static", VisCacheStatic), ("vc_params", VisCacheParams),
                       ("pt_static", PTStatic), ("pt_params", PTParams),
                       ("bdpt_static", BDPTStatic), ("bdpt_params", BDPTParams),
                       ("rpt_static", RestirPTStatic), ("rpt_params", RestirPTParams)):
        for f in dataclasses.fields(cls):
            for k in f.metadata.get("knobs", ()):
                if k.key in reg:
                    raise RuntimeError(f"knob {k.key} declared twice")
                reg[k.key] = dataclasses.replace(k, owner=owner, field=f.name,
                                                 traced=owner in TRACED_OWNERS)
    for k in PENDING:
        reg[k.key] = dataclasses.replace(k, owner="pending", traced=k.kind in ("int", "float"))
    return reg


_REGISTRY: dict[str, Knob] | None = None


def registry() -> dict[str, Knob]:
    """Every declared knob by key (declaration order: render, static, traced, pending)."""
    global _REGISTRY
    if _REGISTRY is None:
        _REGISTRY = _collect()
    return _REGISTRY


VC_OWNERS = ("vc_static", "vc_params")
PT_OWNERS = ("pt_static", "pt_params")
BDPT_OWNERS = ("bdpt_static", "bdpt_params")
RPT_OWNERS = ("rpt_static", "rpt_params")
TRACED_OWNERS = ("params", "vc_params", "pt_params", "render_params", "bdpt_params", "rpt_params")


def consumes(k: Knob, integrator: str, st=None, vc=None, pt=None, rpt=None, bd=None) -> bool:
    """Whether ``integrator`` (with resolved static config ``st``; ``vc``: its ``VisCacheStatic``, None
    without the ``viscache`` feature; ``pt``: its ``PTStatic``; ``rpt`` / ``bd``: its ``RestirPTStatic`` /
    ``BDPTStatic``) consumes knob ``k``."""
    if integrator == "pt" and k.owner in ("static", "params"):  # pt's ReSTIR part (PTStatic.restir_variant)
        rv = pt.restir_variant if pt is not None else None
        if rv is None or (pt.pool_fill and k.key not in PT_POOL_FILL_KNOBS):
            return False
        return consumes(k, rv, st)
    if integrator not in k.used_by:
        return False
    if k.owner in VC_OWNERS:
        return vc is not None and (k.when is None or bool(k.when(vc)))
    if k.owner in PT_OWNERS:
        return k.when is None or pt is None or bool(k.when(pt))
    if k.owner in BDPT_OWNERS:  # ``bd``: the BDPTStatic (bdpt.lvc)
        return k.when is None or bd is None or bool(k.when(bd))
    if k.owner in RPT_OWNERS:  # ``rpt``: the RestirPTStatic (switches such as restir_pt.spatial)
        return k.when is None or rpt is None or bool(k.when(rpt))
    return k.when is None or st is None or bool(k.when(st))


# ---------------------------------------------------------------------------------------------------
# The one boundary: named knob values -> (RenderConfig, Params, effective values)


@dataclass(frozen=True)
class Configured:
    cfg: Any  # RenderConfig (static)
    params: Any  # Params (traced)
    effective: dict  # knob key -> the value the renderer uses (only the knobs this integrator consumes)
    unused: tuple  # keys given that this integrator (with its switches) does not consume


def configure(integrator: str, knob_values: dict[str, Any], width: int, height: int, seed: int = 0,
              strict: bool = True, where: str = "", features=()) -> Configured:
    """``(RenderConfig, Params)`` of ``integrator`` with ``knob_values`` (dotted key -> value) on top of its
    preset, and the effective value of every knob it consumes.

    Every value is range-checked (``KnobError`` names the key and the range).  ``strict``: a knob the
    integrator does not consume (or consumes only under a switch that is off) is an error naming the
    integrators that do; otherwise such keys are returned in ``unused``.  ``features``: the ladder
    variant's features; ``viscache`` gives the integrator the visibility cache (``viscache.*`` knobs
    are consumed only then).  Traced counts raise their
    static capacity field when they exceed the preset's; cross-knob bounds are checked on the result.
    """
    from .render import VARIANTS, Params, RenderConfig, make_params
    from .restir.config import PRESETS, RestirConfigError, RestirParams
    from .viscache import config as vcc
    from .integrators import pt as ptm
    from .integrators import bdpt as bdm
    from .integrators import restir_pt as rpm

    if integrator not in VARIANTS:
        raise KnobError(f"{where}integrator", integrator, f"one of {list(VARIANTS)}")
    reg = registry()
    vals = {}
    for key, v in knob_values.items():
        k = reg.get(key)
        if k is None:
            raise KnobError(where + key, v, f"not a declared knob; known knobs: {', '.join(reg)}")
        if k.owner == "pending":
            raise KnobError(where + key, v, f"{key} is consumed by {k.consumers()} (not implemented yet)")
        vals[key] = k.check(v, where)
    # derived knobs: unset ones that follow a set one
    for k in reg.values():
        if k.follows and k.key not in vals and k.follows in vals and integrator in k.used_by:
            m = dict(k.follow_map)
            vals[k.key] = m.get(vals[k.follows], vals[k.follows])
    render_kw = {"variant": integrator, "width": int(width), "height": int(height)}
    render_param_kw: dict[str, Any] = {}
    static_kw: dict[str, Any] = {}
    param_kw: dict[str, Any] = {}
    vc_static_kw: dict[str, Any] = {}
    vc_param_kw: dict[str, Any] = {}
    pt_static_kw: dict[str, Any] = {}
    pt_param_kw: dict[str, Any] = {}
    bdpt_static_kw: dict[str, Any] = {}
    bdpt_param_kw: dict[str, Any] = {}
    rpt_static_kw: dict[str, Any] = {}
    rpt_param_kw: dict[str, Any] = {}
    has_vc = "viscache" in tuple(features or ())
    if has_vc and integrator not in vcc.HOSTS:
        raise KnobError(where + "features", list(features), f"the viscache feature with one of {list(vcc.HOSTS)}")
    rv = integrator if integrator in PRESETS else None  # the ReSTIR preset whose structure this run uses
    if integrator == "pt":  # pt's ReSTIR part follows its static choices (PTStatic.restir_variant)
        try:
            rv = ptm.PTStatic(**{reg[key].field: v for key, v in vals.items() if reg[key].owner == "pt_static"}).restir_variant
        except ptm.PTConfigError as e:
            raise KnobError(where + e.key, knob_values.get(e.key, e.value), e.allowed) from None
    if rv is not None:
        st0, p0 = PRESETS[rv]
        static_kw, param_kw = dataclasses.asdict(st0), dict(p0)
    for key, v in vals.items():
        k = reg[key]
        user = rv if integrator == "pt" and k.owner in ("static", "params") else integrator
        if user is None or user not in k.used_by or (k.owner in VC_OWNERS and not has_vc):
            continue
        {"render": render_kw, "render_params": render_param_kw, "static": static_kw, "params": param_kw, "vc_static": vc_static_kw,
         "vc_params": vc_param_kw, "pt_static": pt_static_kw, "pt_params": pt_param_kw,
         "bdpt_static": bdpt_static_kw, "bdpt_params": bdpt_param_kw, "rpt_static": rpt_static_kw,
         "rpt_params": rpt_param_kw}[k.owner][k.field] = v
    # capacities follow the traced counts (a count above the preset's capacity raises it)
    if rv is not None:
        for k in reg.values():
            if k.owner == "params" and k.capacity and rv in k.used_by and k.field in param_kw:
                static_kw[k.capacity] = max(int(static_kw[k.capacity]), int(param_kw[k.field]))
    try:
        st = type(PRESETS[rv][0])(**static_kw) if rv is not None else None
        vc = vcc.VisCacheStatic(**vc_static_kw) if has_vc else None
        pts = ptm.PTStatic(**pt_static_kw) if integrator in ("pt", "bdpt", "restir_pt") else None
        bds = bdm.BDPTStatic(**bdpt_static_kw) if integrator == "bdpt" else None
        rps = rpm.RestirPTStatic(**rpt_static_kw) if integrator == "restir_pt" else None
        rc = RenderConfig(restir=st, viscache=vc, pt=pts, bdpt=bds, rpt=rps, **render_kw)
    except (vcc.VisCacheConfigError, ptm.PTConfigError) as e:
        raise KnobError(where + e.key, knob_values.get(e.key, e.value), e.allowed) from None
    except (RestirConfigError, ValueError) as e:
        raise KnobError(where + "config", "", str(e)) from None
    # consumption (switches are known now) and cross-knob bounds
    unused = []
    for key in knob_values:
        k = reg[key]
        if not consumes(k, integrator, st, vc, pts, rps, bds):
            if strict:
                if k.owner in VC_OWNERS and integrator in k.used_by and vc is None:
                    why = f"{integrator} consumes it only with features: [viscache]"
                elif integrator == "pt" and k.owner in ("static", "params") and set(k.used_by) & set(RESTIR_VARIANTS):
                    why = ("pt consumes the ReSTIR knobs only with pt.di_primary = restir_3d | rtxdi_falcor (that "
                           "variant's knobs) or pt.di_secondary = pool (restir_3d's pool-fill knobs: "
                           f"{', '.join(PT_POOL_FILL_KNOBS)})")
                elif integrator in k.used_by:
                    why = f"{integrator} consumes it only with {k.when_doc}"
                else:
                    why = f"{integrator} does not consume it"
                raise KnobError(where + key, knob_values[key], f"{why}; it is consumed by {k.consumers()}")
            unused.append(key)
    for k in reg.values():
        if k.hi_field and consumes(k, integrator, st, vc, pts, rps, bds):
            src = param_kw if k.owner == "params" else static_kw
            bound = getattr(st, k.hi_field)
            if src.get(k.field) is not None and src[k.field] > bound:
                hk = next((x.key for x in reg.values() if x.field == k.hi_field and x.owner == "static"), k.hi_field)
                raise KnobError(where + k.key, src[k.field], f"an integer in [{_num(k.lo)}, {hk}={bound}]")
    ptp = None
    if pts is not None:  # b <= pt.max_bounces and the ranges, naming the key
        try:
            ptp = ptm.make_params(pts, **pt_param_kw)
        except ptm.PTConfigError as e:
            raise KnobError(where + e.key, e.value, e.allowed) from None
    bdp = None
    if bds is not None:
        try:
            bdp = bdm.make_params(**bdpt_param_kw)
        except bdm.BDPTConfigError as e:
            raise KnobError(where + e.key, e.value, e.allowed) from None
    rpp = None
    if rps is not None:
        try:
            rpp = rpm.make_params(rps, **rpt_param_kw)
        except rpm.RestirPTConfigError as e:
            raise KnobError(where + e.key, e.value, e.allowed) from None
    try:
        params = make_params(int(seed), rc, pt=ptp, bdpt=bdp, rpt=rpp, camera_orbit=float(render_param_kw.get("camera_orbit", 0.0)), **({kk: param_kw[kk] for kk in RestirParams.__dataclass_fields__}
                                                        if st is not None else {}))
    except ValueError as e:
        raise KnobError(where + "config", "", str(e)) from None
    if vc is not None:
        params = params.replace(viscache=vcc.make_params(**vc_param_kw))
    return Configured(cfg=rc, params=params, effective=effective_values(rc, params), unused=tuple(unused))


def effective_values(rc, params) -> dict[str, Any]:
    """Every knob ``rc.variant`` consumes, read back from the objects the renderer receives."""
    import numpy as np

    out = {}
    st = rc.restir
    vc = getattr(rc, "viscache", None)
    traced = {"params": params.restir, "vc_params": params.viscache, "pt_params": params.pt, "render_params": params,
              "bdpt_params": params.bdpt, "rpt_params": params.rpt}
    for k in registry().values():
        if k.owner == "pending" or not consumes(k, rc.variant, st, vc, getattr(rc, "pt", None), getattr(rc, "rpt", None),
                                                  getattr(rc, "bdpt", None)):
            continue
        if k.when_params is not None and not bool(k.when_params(traced[k.owner])):
            continue  # inert under the traced values it was given (e.g. rr_start at pt.rr off)
        if k.owner == "render":
            v = getattr(rc, k.field)
        elif k.owner == "static":
            v = getattr(st, k.field)
        elif k.owner == "vc_static":
            v = getattr(vc, k.field)
        elif k.owner == "pt_static":
            v = getattr(rc.pt, k.field)
        elif k.owner == "bdpt_static":
            v = getattr(rc.bdpt, k.field)
        elif k.owner == "rpt_static":
            v = getattr(rc.rpt, k.field)
        else:
            a = np.asarray(getattr(traced[k.owner], k.field))
            # float32 leaves read back as the shortest decimal that round-trips (0.2, not 0.2000000029)
            v = float(np.format_float_positional(np.float32(a), unique=True)) if a.dtype.kind == "f" else a.item()
        if k.kind == "subset":
            v = "+".join(v)  # a table cell: nee+candidate+final
        elif k.kind == "int":
            v = int(v)
        elif k.kind == "float":
            v = float(v)
        elif k.kind == "bool":
            v = bool(v)
        out[k.key] = v
    return out


__all__ = ["Knob", "KnobError", "Configured", "configure", "effective_values", "registry", "consumes",
           "knob", "knobs", "preset", "preset_values", "traced_fields", "PENDING", "PENDING_CHOICES", "RTXDI_PRESETS", "POOL_VARIANTS",
           "RESTIR_VARIANTS", "ALL_VARIANTS"]
