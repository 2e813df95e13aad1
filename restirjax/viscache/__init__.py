"""World-space visibility cache (spec: ``../shared/docs/viscache.md``).

``config`` (``VisCacheStatic``, ``VisCacheParams``, validation), ``table`` (pure functions on the SoA
table: ``lookup``, ``decide``, ``claim``, ``update``), ``query`` (addressing, decisions, the estimate,
lane records) and ``stage`` (the frame's hooks: the querier each stage asks, the one update after the
last stage).  Integrators reach it only through ``restirjax.rayquery.shadow_cached``.
"""
from .config import VisCacheConfigError, VisCacheParams, VisCacheStatic, make_params  # noqa: F401
