"""Ladder configs: composition through Hydra's compose API, the step=17 form, validation, availability."""
import dataclasses

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from ladder import config as lc
from ladder import runner, steps
from ladder.config import LadderConfigError, normalize_overrides, validate


def test_every_step_file_composes_and_validates(make_cfg):
    for p in steps.step_files():
        cfg = make_cfg(f"step={p.stem[5:]}")
        assert cfg.step.id == int(p.stem[5:])
        validate(cfg)  # defined steps are valid configs (availability is a separate question)


@pytest.mark.parametrize("tok,sid", [("0", 0), ("00", 0), ("1", 1), ("01", 1), ("step_01", 1), ("17", 17)])
def test_step_int_forms(make_cfg, tok, sid):
    assert make_cfg(f"step={tok}").step.id == sid


def test_normalize_overrides_sweeps():
    assert normalize_overrides(["step=00,1", "scene=a"]) == ["step=step_00,step_01", "scene=a"]
    assert normalize_overrides(["step=[0,17]"]) == ["step=[step_00,step_17]"]
    assert normalize_overrides(["+step=3"]) == ["+step=step_03"]
    assert normalize_overrides(["steps=1"]) == ["steps=1"]


def test_command_line_wins_over_step_file(make_cfg):
    cfg = make_cfg("step=1", "spp=8", "seeds=2", "scene=[cornell_1al,cornell_3al]", "res=48", "viscache.vt=0.3")
    assert cfg.step.id == 1 and cfg.spp == 8 and cfg.seeds == 2 and cfg.res == 48
    assert list(cfg.scene) == ["cornell_1al", "cornell_3al"] and cfg.viscache.vt == 0.3
    d = make_cfg("step=1")
    assert list(d.spp) == [4, 16] and len(d.scene) == 7 and d.step.baseline == "power"
    assert lc.resolution(make_cfg("step=0", "width=40")) == (40, 64)


def test_carries_are_ladder_md_defaults():
    """LADDER.md's canonical carries are the cell-pool variants' declared defaults (the ladder's knob
    values are unset unless a step or the user sets them)."""
    from restirjax.knobs import configure

    e = configure("restir_3d", {"pool.prepass": True}, 16, 16).effective
    assert (e["pool.slots_per_cell"], e["pool.k_pre"], e["pool.k_pool"], e["pool.m_cap"], e["pool.bayer_n"]) == \
        (128, 32, 16, 5, 4)
    assert (e["main.sampler"], e["pool.prepass_sampler"], e["pool.read_convention"]) == \
        ("light_bvh", "pdf_mipmap", "reader_eval")
    assert (e["restir.bias_correction"], e["restir.spatial.radius"], e["restir.spatial.samples"],
            e["restir.spatial.iterations"]) == ("basic", 30.0, 1, 1)
    assert configure("restir_3d", {}, 16, 16).effective["pool.prepass"] is False
    f = configure("rtxdi_falcor", {}, 16, 16).effective
    assert (f["restir.m_cap"], f["restir.bias_correction"], f["restir.spatial.radius"],
            f["restir.spatial.iterations"]) == (20, "basic", 30.0, 5)


BAD = [
    ("scene=nowhere", "scene='nowhere'", "cornell_1al"),
    ("spp=0", "spp=0", "[1, 1048576]"),
    ("spp=[4,-2]", "spp=-2", "[1, 1048576]"),
    ("seeds=0", "seeds=0", "[1, 1000]"),
    ("res=0", "res=0", "[1, 8192]"),
    ("height=9000", "height=9000", "[1, 8192]"),
    ("viscache.vt=1.5", "viscache.vt=1.5", "[0, 1]"),
    ("viscache.vt=-0.01", "viscache.vt=-0.01", "[0, 1]"),
    ("viscache.ct=-1", "viscache.ct=-1", "[0, .inf]"),
    ("pool.k_pool=5000", "pool.k_pool=5000", "[0, 4096]"),
    ("pool.slots_per_cell=0", "pool.slots_per_cell=0", "[1, 4096]"),
    ("pool.m_cap=0", "pool.m_cap=0", "[1, 1000000]"),
    ("restir.m_cap=0", "restir.m_cap=0", "[1, 1000000]"),
    ("pool.bayer_n=3", "pool.bayer_n=3", "a power of two in [1, 16]"),
    ("restir.spatial.samples=33", "restir.spatial.samples=33", "[0, 32]"),
    ("restir.bias_correction=sometimes", "restir.bias_correction='sometimes'", "'pairwise'"),
    ("pool.prepass=3", "pool.prepass=3", "true or false"),
    ("restir.spatial.radius=nan", "restir.spatial.radius=nan", "[0, 10000]"),
    ("reference.spp=0", "reference.spp=0", "[1, "),
    ("sampler=magic", "sampler='magic'", "light_bvh"),
    ("variant=rtxdi_falcor", "variant='rtxdi_falcor'", "vanilla"),
    ("warmup=-1", "warmup=-1", "[0, "),
    ("embree_threads=-1", "embree_threads=-1", "[0, 256]"),
]


@pytest.mark.parametrize("override,key_value,allowed", BAD)
def test_validation_names_key_value_and_range(make_cfg, override, key_value, allowed):
    cfg = make_cfg("step=0", override)
    with pytest.raises(LadderConfigError) as ei:
        validate(cfg)
    msg = str(ei.value)
    assert msg.startswith(key_value + " is not allowed: "), msg
    assert allowed in msg


def _plan(cfg):
    """Everything ``run_step`` checks before rendering: validate, then plan every run (stand-in scenes)."""
    from ladder import runner

    validate(cfg)
    p = steps.plan_variants(cfg.step, runner.select_variants(cfg), True)
    scenes = [(s, s, None, []) for s in lc.as_list(cfg.scene)]
    return runner.plan_runs(cfg, scenes, p.run)


def test_variant_param_cross_check(make_cfg):
    cfg = make_cfg("step=9", "scene=cornell_1al")
    OmegaConf.update(cfg, "step.variants.2.params", {"pool.k_pool": 64, "pool.slots_per_cell": 32}, merge=False)
    with pytest.raises(LadderConfigError, match=r"step.variants\[2\] \(restir_3d\).params.pool.k_pool=64 is not "
                                                r"allowed: an integer in \[0, pool.slots_per_cell=32\]"):
        _plan(cfg)


def test_knob_not_consumed_is_refused(make_cfg):
    # a variant's own param that its integrator does not consume (or only under a switch that is off)
    cfg = make_cfg("step=9", "scene=cornell_1al")
    OmegaConf.update(cfg, "step.variants.1.params", {"pool.k_pool": 8}, merge=False)
    with pytest.raises(LadderConfigError, match=r"rtxdi_falcor does not consume pool.k_pool.*consumed by restir_2d, "
                                                r"restir_3d"):
        _plan(cfg)
    cfg = make_cfg("step=9", "scene=cornell_1al")
    OmegaConf.update(cfg, "step.variants.2.params", {"pool.k_pre": 8}, merge=False)
    with pytest.raises(LadderConfigError, match=r"with pool.prepass=true"):
        _plan(cfg)
    # a top-level knob that no variant of the step consumes
    with pytest.raises(LadderConfigError, match=r"pool.k_pool=8 is not allowed: no variant of step 02 .*consumed by "
                                                r"restir_2d, restir_3d"):
        _plan(make_cfg("step=2", "scene=cornell_1al", "pool.k_pool=8"))
    # ... but one that some variants consume applies to those only
    runs = _plan(make_cfg("step=9", "scene=cornell_1al", "spp=[4]", "seeds=1", "pool.k_pool=8"))
    got = {r.variant: r.knob_dict().get("pool.k_pool") for r in runs}
    assert got == {"vanilla": None, "rtxdi_falcor": None, "restir_3d": 8}


def test_rows_record_effective_values_and_overrides_reach_the_renderer(make_cfg):
    """The three defects of the knob-registry issue: preset values recorded, explicit values applied even
    when they equal the schema's old default, a command-line value replaces the step's sweep axis."""
    runs = {r.variant: r for r in _plan(make_cfg("step=2", "scene=cornell_1al", "spp=[4]", "seeds=1"))}
    lib, fal = runs["rtxdi_library"].knob_dict(), runs["rtxdi_falcor"].knob_dict()
    assert (lib["restir.spatial.radius"], lib["restir.bias_correction"], lib["restir.temporal.bias_correction"],
            lib["restir.boiling_filter"]) == (32.0, "basic", "raytraced", 0.2)
    assert fal["restir.spatial.iterations"] == 5 and runs["rtxdi_falcor"].sampler == "presampled_tiles(pdf_mipmap)"
    one = {r.variant: r for r in _plan(make_cfg("step=2", "scene=cornell_1al", "spp=[4]", "seeds=1",
                                                "restir.spatial.iterations=1"))}
    assert one["rtxdi_falcor"].knob_dict()["restir.spatial.iterations"] == 1
    assert one["rtxdi_falcor"].static == runs["rtxdi_falcor"].static  # traced: same compiled frame
    assert one["rtxdi_falcor"].knobs != runs["rtxdi_falcor"].knobs
    assert one["vanilla"].knobs == runs["vanilla"].knobs  # vanilla does not consume it
    rc, params = lc.to_runtime(one["rtxdi_falcor"])
    assert int(params.restir.spatial_iterations) == 1
    b3 = _plan(make_cfg("step=5", "scene=cornell_1al", "spp=[4]", "seeds=1", "pool.bayer_n=2"))
    assert {r.knob_dict()["pool.bayer_n"] for r in b3} == {2}
    b24 = _plan(make_cfg("step=5", "scene=cornell_1al", "spp=[4]", "seeds=1", "pool.bayer_n=[2,4]"))
    assert {r.knob_dict()["pool.bayer_n"] for r in b24} == {2, 4}
    # the sweep over pool.k_pre reaches only the pre-pass variants; the others render once per bayer_n
    full = _plan(make_cfg("step=5", "scene=cornell_1al", "spp=[4]", "seeds=1"))
    per = {}
    for r in full:
        per.setdefault(r.variant, set()).add((r.knob_dict().get("pool.k_pre"), r.knob_dict()["pool.bayer_n"]))
    assert per["prepass_power"] == {(k, b) for k in (32, 64) for b in (1, 2, 4, 8)}
    assert per["no_prepass"] == {(None, b) for b in (1, 2, 4, 8)}


def _fake_step(baseline, labels_samplers):
    vs = [OmegaConf.create({"label": l, "integrator": i, "sampler": s, "features": []}) for l, i, s in labels_samplers]
    return OmegaConf.create({"id": 1, "title": "Emissive samplers", "baseline": baseline}), vs


def test_partial_step_runs_subset_or_refuses(monkeypatch):
    monkeypatch.setattr(steps, "implemented_samplers", lambda: ("uniform", "power"))
    st, vs = _fake_step("power", [("uniform", "vanilla", "uniform"), ("power", "vanilla", "power"),
                                  ("light_bvh", "vanilla", "light_bvh"), ("pdf_mipmap", "vanilla", "pdf_mipmap")])
    p = steps.plan_variants(st, vs, allow_partial=True)
    assert [v.label for v in p.run] == ["uniform", "power"] and not p.refusal
    assert p.skipped == [("light_bvh", "sampler 'light_bvh' not implemented"),
                         ("pdf_mipmap", "sampler 'pdf_mipmap' not implemented")]
    q = steps.plan_variants(st, vs, allow_partial=False)
    assert "cannot run in full: not implemented" in q.refusal and "allow_partial=true" in q.refusal


def test_step17_resolves_and_runs_in_full(make_cfg):
    """pt runs with and without the visibility cache (pt hosts it at every path vertex): nothing is skipped,
    and the cache variants carry pt.vis_secondary=readwrite."""
    cfg = make_cfg("step=17", "scene=sponza")
    assert cfg.step.id == 17 and cfg.scene == "sponza"
    p = steps.plan_variants(cfg.step, list(cfg.step.variants), True)
    assert p.refusal == "" and not p.skipped
    assert [v.label for v in p.run] == ["pt_vanilla", "pt_bvh", "pt_cache_cv", "pt_cache_skip"]
    assert all(v.params["pt.vis_secondary"] == "readwrite" for v in p.run if "viscache" in v.features)
    rows = {r["id"]: r for r in steps.list_steps()}
    assert rows[0]["runnable"] and rows[17]["runnable"] and rows[17]["status"] == "runnable"
    # pt rows are scored against the pt reference of their own b
    runs = runner.plan_runs(cfg, [("sponza", "sponza", None, [])],
                            steps.plan_variants(cfg.step, list(cfg.step.variants), True).run, warn=False)
    assert {runner.reference_of(r) for r in runs} == {("pt", 0, -1), ("pt", 1, -1), ("pt", 4, -1)}


def test_to_runtime_is_plain():
    from restirjax.render import Params, RenderConfig

    run = lc.RunSpec(scene="cornell_1al", scene_used="cornell_1al", variant="v", integrator="restir_3d",
                     sampler="light_bvh", features=(), width=16, height=8, spp=4, seed=7, warmup=0, accel="auto",
                     applied=(("pool.k_pool", 8), ("restir.spatial.radius", 12.0)), knobs=())
    rc, params = lc.to_runtime(run)
    assert isinstance(rc, RenderConfig) and isinstance(params, Params)
    assert (rc.variant, rc.width, rc.height, rc.restir.cell_space) == ("restir_3d", 16, 8, "world")
    assert int(params.seed) == 7 and int(params.restir.k_pool) == 8 and float(params.restir.spatial_radius) == 12.0


@pytest.mark.parametrize("launcher,target", [
    ("joblib", "JoblibLauncher"), ("submitit_local", "LocalLauncher"),
    ("ladder_submitit_local", "LocalLauncher"), ("ladder_slurm", "SlurmLauncher")])
def test_launcher_configs_compose(launcher, target):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher" if "joblib" in launcher
                        else "hydra_plugins.hydra_submitit_launcher")
    lc.register_configs()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(steps.CONFIG_DIR), version_base="1.3"):
            cfg = compose("ladder", overrides=["step=step_00", f"hydra/launcher={launcher}"], return_hydra_config=True)
        assert cfg.hydra.launcher._target_.endswith(target)
        assert cfg.hydra.callbacks.aggregate._target_ == "ladder.callbacks.AggregateCallback"
        if launcher == "ladder_slurm":
            assert cfg.hydra.launcher.gpus_per_node == 1
    finally:
        GlobalHydra.instance().clear()


def test_missing_asset_runs_the_labelled_proxy(make_cfg, monkeypatch):
    from ladder import runner

    monkeypatch.delenv("RESTIRJAX_ASSETS", raising=False)
    cfg = make_cfg("step=0", "scene=[cornell_1al,bistro_interior]")
    got = runner.resolve_scenes(cfg)
    assert [(a, u) for a, u, _s, _n in got] == [("cornell_1al", "cornell_1al"), ("bistro_interior", "bistro_interior_proxy")]
    assert "(proxy)" in got[1][2].label and "ran `bistro_interior_proxy` (proxy)" in got[1][3][0]
    strict = make_cfg("step=0", "scene=bistro_interior", "proxy_fallback=false")
    with pytest.raises(LadderConfigError, match=r"scene='bistro_interior' is not allowed"):
        runner.resolve_scenes(strict)


def _fake_rendering(monkeypatch, tmp_path, nonfinite: float = 0.0, value: float = 0.45):
    """Replace the renderer and the reference with constant images (the ladder's bookkeeping under test):
    renders of ``value`` against a reference of 0.5."""
    import numpy as np

    import restirjax.reference
    import restirjax.render

    def fake_render(scene, cfg, spp, **kw):
        img = np.full((cfg.height, cfg.width, 3), value, np.float32)
        stats = {"shaded": 64.0, "shadow_rays": 32.0, "vis_queries": 64.0, "rays": 160.0, "nonfinite": nonfinite,
                 "rays_traced_pct": 50.0, "shadow_rays_per_px": 0.5, "rays_per_px": 2.5, "pool_collisions": 0.0}
        return restirjax.render.RenderResult(image=img, spp=spp, stats=stats, ms_per_frame=1.0, frame_ms=[1.0],
                                             compile_s=0.0)

    def fake_reference(scene, w, h, **kw):
        z = np.full((h, w, 3), 0.5, np.float32)
        return z, z, tmp_path / "ref.exr"

    monkeypatch.setattr(restirjax.render, "render", fake_render)
    monkeypatch.setattr(restirjax.reference, "ensure_reference", fake_reference)


def test_nonfinite_frame_fails_the_run_unless_allowed(make_cfg, monkeypatch, tmp_path):
    """A NaN/Inf counted by the renderer marks the run failed (recorded, listed in tables.md)."""
    from ladder import runner

    _fake_rendering(monkeypatch, tmp_path, nonfinite=3.0)
    for allow, status, failed in (("false", "failed: 3 non-finite pixel values", 1), ("true", "ok", 0)):
        cfg = make_cfg("step=0", "scene=cornell_1al", "res=8", "spp=1", "seeds=1", "warmup=0", "flip=false",
                       "progress=false", "jax_cache=false", f"results_dir={tmp_path / allow}", "name=nan",
                       f"allow_nonfinite={allow}")
        s = runner.run_step(cfg, tmp_path / allow / "out")
        assert s["failed"] == failed
        import pandas as pd

        df = pd.read_parquet(tmp_path / allow / "out" / "metrics.parquet")
        assert df["status"].tolist() == [status] and df["nonfinite"].tolist() == [3]
        md = (tmp_path / allow / "out" / "tables.md").read_text()
        assert ("FAILED run: Cornell box, 1 area light / vanilla x1 seed 0" in md) == (allow == "false")


def test_sweep_replaced_on_the_command_line_is_what_config_yaml_and_rows_record(make_cfg, monkeypatch, tmp_path):
    """step 05 with pool.bayer_n=2: config.yaml's sweep has no bayer_n axis, every row says 2, the
    runs that do not consume pool.k_pre are rendered once and named without it (fake renders)."""
    import pandas as pd

    from ladder import runner

    _fake_rendering(monkeypatch, tmp_path)
    cfg = make_cfg("step=5", "scene=cornell_1al", "res=8", "spp=[1]", "seeds=1", "warmup=0", "flip=false",
                   "progress=false", "jax_cache=false", f"results_dir={tmp_path}", "name=b2", "pool.bayer_n=2")
    s = runner.run_step(cfg, tmp_path / "out")
    written = OmegaConf.load(tmp_path / "out" / "config.yaml")
    assert dict(written.step.sweep) == {"pool.k_pre": [32, 64]} and written.pool.bayer_n == 2
    df = pd.read_parquet(tmp_path / "out" / "metrics.parquet")
    assert set(df["pool.bayer_n"]) == {2} and s["total"] == 3 * 2 + 2
    assert df[df["variant"] == "no_prepass"]["pool.k_pre"].isna().all()
    imgs = sorted(p.name for p in (tmp_path / "out" / "images").glob("*no_prepass*.exr"))
    assert imgs == ["cornell_1al__no_prepass__x1.exr"]


def test_nonfinite_metric_fails_the_run(make_cfg, monkeypatch, tmp_path):
    """An image identical to its reference (psnr inf) or any NaN metric is a failed run, never a perfect one."""
    import pandas as pd

    import restirjax.metrics
    from ladder import runner

    _fake_rendering(monkeypatch, tmp_path, value=0.5)  # image == reference: psnr inf
    cfg = make_cfg("step=0", "scene=cornell_1al", "res=8", "spp=1", "seeds=1", "warmup=0", "flip=false",
                   "progress=false", "jax_cache=false", f"results_dir={tmp_path}", "name=inf")
    s = runner.run_step(cfg, tmp_path / "out")
    df = pd.read_parquet(tmp_path / "out" / "metrics.parquet")
    assert s["failed"] == 1 and df["status"].iloc[0].startswith("failed: non-finite metric psnr=inf")
    real = restirjax.metrics.compute_metrics
    monkeypatch.setattr(restirjax.metrics, "compute_metrics", lambda *a, **k: {**real(*a, **k), "rmse": float("nan")})
    cfg = make_cfg("step=0", "scene=cornell_1al", "res=8", "spp=1", "seeds=1", "warmup=0", "flip=false",
                   "progress=false", "jax_cache=false", f"results_dir={tmp_path / 'n'}", "name=nan")
    assert runner.run_step(cfg, tmp_path / "n" / "out")["failed"] == 1


@pytest.mark.parametrize("override,key", [("+pt.level_rulez=cone", "pt.level_rulez"), ("+foo=1", "foo"),
                                          ("+step.variants.0.foo=1", "step.variants[0].foo"),
                                          ("+reference.seed=3", "reference.seed")])
def test_a_key_nothing_reads_is_refused_not_ignored(make_cfg, override, key):
    """``+key=value`` passes Hydra's struct check; a key no part of the ladder reads must be an error (a row
    would otherwise claim a setting that never rendered)."""
    with pytest.raises(lc.LadderConfigError) as e:
        lc.validate(make_cfg("step=17", override))
    assert e.value.key == key
    for step in ("step=14", "step=20"):  # open dicts (step.sweep, carry_rules, a variant's params) hold any key
        lc.validate(make_cfg(step))
