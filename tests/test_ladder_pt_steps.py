"""The path tracer's ladder steps (17, 19, 20): pending rows skipped with their reason, inert knobs planned once,
int carries stay ints."""
import pandas as pd
import pytest

from ladder import carries as C
from ladder import config as lc
from ladder import runner, steps


def _plan(cfg):
    plan = steps.plan_variants(cfg.step, runner.select_variants(cfg), True)
    scenes = [(s, s, None, []) for s in lc.as_list(cfg.scene)]
    return plan, runner.plan_runs(cfg, scenes, plan.run, warn=False)


def _planned_counts(make_cfg, tmp_path, step, scene, counts):
    """The step's runs on one scene at 1 seed and x4, after checking that nothing is skipped and that each variant
    plans ``counts[label]`` runs."""
    plan, runs = _plan(make_cfg(f"step={step}", f"scene={scene}", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    assert plan.skipped == []
    got = {}
    for r in runs:
        got[r.variant] = got.get(r.variant, 0) + 1
    assert got == counts
    return runs


def test_step20_plans_the_pool_row_and_inert_knobs_once(make_cfg, tmp_path):
    plan, runs = _plan(make_cfg("step=20", "scene=cornell_1al", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    assert plan.skipped == []
    by = {}
    for r in runs:
        by.setdefault(r.variant, []).append(r)
    # pt.n_local_secondary 1/4/8 x pt.bounces 1/4: the vanilla-DI row does not consume K, so it renders once per b
    assert len(by["di_vanilla"]) == 2 and len(by["di_ris"]) == len(by["di_ris_proxy"]) == len(by["di_pool"]) == 6
    assert all("pt.n_local_secondary" not in r.knob_dict() for r in by["di_vanilla"])
    assert sorted({r.knob_dict()["pt.n_local_secondary"] for r in by["di_ris"]}) == [1, 4, 8]


def test_a_pending_choice_set_directly_is_a_config_error(make_cfg, tmp_path, monkeypatch):
    """The pending-choice mechanism (a declared choice whose implementation is not there yet), on a fake entry:
    a step variant naming it lists itself as skipped; set directly, it is refused at planning time."""
    import restirjax.knobs as K

    monkeypatch.setitem(K.PENDING_CHOICES, "pt.di_secondary", {"pool": "fake: pretend the pool is not there",
                                                                 "bogus": "fake: a choice with no consumer"})
    plan, _runs = _plan(make_cfg("step=20", "scene=cornell_1al", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    assert [lab for lab, _ in plan.skipped] == ["di_pool"] and "fake" in plan.skipped[0][1]
    cfg = make_cfg("step=17", "scene=cornell_1al", "pt.di_secondary=bogus", f"results_dir={tmp_path}")
    lc.validate(cfg)  # declared, so the config itself is well formed ...
    with pytest.raises(lc.LadderConfigError) as e:  # ... but nothing can render it
        _plan(cfg)
    assert e.value.key == "pt.di_secondary" and "['vanilla', 'ris', 'pool']" in str(e.value)


def test_rr_knobs_at_rr_off_are_inert_in_a_sweep(make_cfg, tmp_path):
    cfg = make_cfg("step=17", "scene=cornell_1al", "variant=pt_vanilla", "seeds=1", "spp=[4]", "pt.rr=false",
                   "pt.rr_start=[1,3,5]", f"results_dir={tmp_path}")
    _plan_, runs = _plan(cfg)
    assert len(runs) == 3  # b = 0 / 1 / 4 once each, not x3 rr_start values
    assert all("pt.rr_start" not in r.knob_dict() for r in runs)


def test_step19_plans_the_primary_di_row(make_cfg, tmp_path):
    plan, runs = _plan(make_cfg("step=19", "scene=cornell_1al", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    assert plan.skipped == []
    assert {r.sampler for r in runs} == {"power", "light_bvh", "pdf_mipmap"} and len(runs) == 8
    r3 = [r for r in runs if r.variant == "pt_bvh_restir3d"]
    assert len(r3) == 2 and all(r.knob_dict()["pt.di_primary"] == "restir_3d" for r in r3)


def test_an_int_carry_stays_an_int_when_its_column_has_nan_rows(make_cfg):
    st = make_cfg("step=20").step
    rows = [{"variant": v, "spp": 16, "seed": s, "pt.di_secondary": d, "pt.n_local_secondary": k, "err_pct": e + s * 0.01}
            for v, d, k, e in (("di_vanilla", "vanilla", float("nan"), 5.0), ("di_ris", "ris", 1.0, 4.0),
                               ("di_ris", "ris", 4.0, 4.0), ("di_ris", "ris", 8.0, 3.0)) for s in range(3)]
    out = C.decide(pd.DataFrame(rows), st)
    assert out["pt.n_local_secondary"]["value"] == 8 and isinstance(out["pt.n_local_secondary"]["value"], int)
    assert out["pt.di_secondary"]["value"] == "ris"


@pytest.mark.parametrize("step,n_runs,labels", [
    (21, 10, {"rule_camera", "rule_primary", "rule_cone", "rule_pdf", "rule_fixed"}),
    (22, 24, {"bias_m1", "bias_0", "bias_1", "bias_2"}),
    (23, 24, {"plain_keys", "normal_keys"}),
    (24, 3 + 18, {"pt_power", "canonical"}),
    (25, 6, {"depth_1", "depth_2", "depth_all"}),
])
def test_multilevel_steps_plan_their_rows(make_cfg, tmp_path, step, n_runs, labels):
    """Steps 21-25 (pathtracing.md §6): every row renders the pool at x_j (pt power in 24 excepted), inert
    knobs are planned once (24: jitter x dither do not multiply pt power), the level knobs reach the runs."""
    plan, runs = _plan(make_cfg(f"step={step}", "scene=cornell_1al", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    assert plan.skipped == [] and {r.variant for r in runs} == labels and len(runs) == n_runs
    for r in runs:
        kd = r.knob_dict()
        assert kd.get("pt.di_secondary") == ("vanilla" if r.variant == "pt_power" else "pool")
    if step == 21:
        assert {r.knob_dict()["pt.level_rule"] for r in runs} == {"camera", "primary", "cone", "pdf", "fixed"}
    if step == 22:
        assert {(r.knob_dict()["pt.level_bias"], r.knob_dict()["pt.c_pdf"]) for r in runs} == \
            {(b, c) for b in (-1.0, 0.0, 1.0, 2.0) for c in (0.03, 0.1, 0.3)}
    if step == 23:
        assert {(r.knob_dict()["pt.write_levels"], r.knob_dict()["pt.read_fallback"], r.knob_dict()["pt.key_normal"],
                 r.knob_dict()["pt.bounces"]) for r in runs} == \
            {(w, f, k, b) for w in (0, 1, 2) for f in (0, 1) for k in (False, True) for b in (1, 4)}
    if step == 25:
        assert {r.knob_dict()["pt.pool_write_depth"] for r in runs} == {0, 1, 2}
    if step == 24:
        can = [r.knob_dict() for r in runs if r.variant == "canonical"]
        assert {(k["pt.jitter"], k["pt.level_dither"], k["pt.bounces"]) for k in can} == \
            {(j, d, b) for j in (0.0, 0.5, 1.0) for d in (False, True) for b in (1, 2, 4)}


@pytest.mark.parametrize("step,counts", [
    (26, {"di_vanilla": 2, "pool_budget": 18}),
    (27, {"reader_eval": 2, "conv_a": 2, "conv_b_writer_pdf": 2}),
    (28, {"age_never": 4, "age_4": 4, "age_16": 4, "age_64": 4}),
    (29, {"vis_off": 2, "vis_read": 2, "vis_readwrite": 2}),
    (30, {"offset_0": 2, "offset_1": 2, "offset_2": 2, "offset_3": 2}),
    (31, {"depth_all": 2, "depth_1": 2, "depth_2": 2, "depth_4": 2}),
    (32, {"canonical_24": 2, "canonical_31": 2, "pt_power": 2}),
    (34, {"rr_off": 1, "rr_on": 12}),
])
def test_ws_di_and_multibounce_steps_plan(make_cfg, tmp_path, step, counts):
    """Steps 26–32, 34 plan without skipped rows; knobs inert in a row (the budget at vanilla DI, the roulette's at
    pt.rr false) do not multiply it."""
    runs = _planned_counts(make_cfg, tmp_path, step, "cornell_1al", counts)
    if step == 27:
        assert {r.knob_dict()["pool.read_convention"] for r in runs} == {"reader_eval", "conv_a", "conv_b_writer_pdf"}
    if step == 34:
        assert all(r.knob_dict()["pt.bounces"] == 8 for r in runs)
    if step == 32:
        kd = {r.variant: r.knob_dict() for r in runs}
        assert kd["canonical_31"]["pt.vis_secondary"] == "readwrite" and "pt.vis_secondary" not in kd["canonical_24"]
        assert kd["canonical_24"]["pt.pool_write_depth"] == 1 and kd["pt_power"]["pt.di_secondary"] == "vanilla"
    if step == 28:
        assert {r.knob_dict()["pt.pool_max_age"] for r in runs} == {0, 4, 16, 64}


def test_step35_plans_cache_modes(make_cfg, tmp_path):
    plan, runs = _plan(make_cfg("step=35", "scene=cornell_3al", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    assert plan.skipped == []
    by = {}
    for r in runs:
        by.setdefault(r.variant, []).append(r.knob_dict())
    assert len(by["cache_off"]) == 2 and all("viscache.q_min" not in k for k in by["cache_off"])
    assert {k["viscache.mode"] for k in by["cv_rr"]} == {"cv_rr"}
    assert sorted({k["viscache.q_min"] for k in by["cv_rr"]}) == [0.02, 0.0625, 0.25]


def test_a_step_whose_rows_are_all_pending_cannot_run(make_cfg, tmp_path, monkeypatch):
    """A step whose selected rows all need a pending choice raises StepUnavailable (the CLI's exit 3) before
    rendering, naming the step and why; the app maps it to EXIT_UNAVAILABLE."""
    import restirjax.knobs as K
    from ladder import app

    monkeypatch.setitem(K.PENDING_CHOICES, "pt.di_secondary", {"pool": "fake: pretend the pool is not there"})
    cfg = make_cfg("step=20", "scene=cornell_1al", "variant=di_pool", "seeds=1", "spp=[4]", f"results_dir={tmp_path}")
    with pytest.raises(lc.StepUnavailable, match=r"step 20 \(.*\) cannot run: not implemented: di_pool: pt.di_secondary=pool: fake"):
        runner.run_step(cfg, tmp_path / "out")
    assert not list(tmp_path.rglob("metrics.parquet")) and app.EXIT_UNAVAILABLE == 3


@pytest.mark.parametrize("step,counts", [
    (33, {"canonical_32": 3 + 4 + 5 + 6 + 8 + 9}),  # only_bounce -1 ... b at each b of 1/2/3/4/6/8
    (36, {"cv_off": 2, "rad": 6, "rad_cell_rule": 6}),
    (37, {"cv_off": 1, "rad": 9}),
    (38, {"rad": 2, "biased_terminate": 2}),
    (39, {"no_cv": 3, "cv_rr": 3, "cv_rr_rad": 3}),
    (40, {"canonical_32": 4, "canonical_40": 4}),
])
def test_cv_and_per_bounce_steps_plan(make_cfg, tmp_path, step, counts):
    """Steps 33, 36–40 plan without skipped rows: cv.* knobs at pt.cv.mode off are inert (cv_off renders once per
    b), and step 33 plans no bounce k of a b < k path tracer."""
    runs = _planned_counts(make_cfg, tmp_path, step, "cornell_3al", counts)
    kd = [r.knob_dict() for r in runs]
    if step == 33:
        assert all(k["pt.only_bounce"] <= k["pt.bounces"] for k in kd)
        assert {runner.reference_of(r) for r in runs if r.knob_dict()["pt.only_bounce"] == 2} == {("pt", 2, 2)}
        assert {runner.reference_of(r) for r in runs if r.knob_dict()["pt.only_bounce"] < 0} == \
            {("pt", b, -1) for b in (1, 2, 3, 4, 6, 8)}
    if step == 36:
        assert all("pt.cv.start" not in k for k in kd if k["pt.cv.mode"] == "off")
        assert sorted({k["pt.cv.start"] for k in kd if k["pt.cv.mode"] == "rad"}) == [2, 3, 4]
    if step == 38:
        assert {k["pt.cv.mode"] for k in kd} == {"rad", "biased_terminate"}
        assert all("pt.cv.alpha" not in k for k in kd if k["pt.cv.mode"] == "biased_terminate")


def test_per_bounce_table_shows_energy_and_truncation_columns():
    from ladder import tables

    df = pd.DataFrame([
        {"scene_label": "s", "variant": "v", "spp": 4, "pt.bounces": 2, "pt.only_bounce": -1, "err_pct": 3.0,
         "energy_pct": 100.1, "trunc_err_pct": 5.0, "trunc_bias_pct": -2.0, "rays_per_px": 4.0},
        {"scene_label": "s", "variant": "v", "spp": 4, "pt.bounces": 2, "pt.only_bounce": 1, "err_pct": 9.0,
         "energy_pct": 12.5, "trunc_err_pct": float("nan"), "trunc_bias_pct": float("nan"), "rays_per_px": 4.0},
    ])
    t = tables.per_bounce_table(df, 4)
    assert "energy%" in t and "err% vs ref(B)" in t and "12.50" in t and "5.00" in t
    t2 = tables.per_bounce_table(df.drop(columns=["energy_pct", "trunc_err_pct", "trunc_bias_pct"]), 4)
    assert "energy%" not in t2 and "ref(B)" not in t2


def test_only_bounce_reference_keys_and_range(tmp_path):
    from restirjax import reference as ref
    from restirjax.scene.registry import load_scene

    sc = load_scene("cornell_1al")
    k_full = ref.reference_key(sc, 8, 8, 16, "power", "pt", 2)
    assert k_full == ref.reference_key(sc, 8, 8, 16, "power", "pt", 2, -1)  # existing keys unchanged
    assert k_full != ref.reference_key(sc, 8, 8, 16, "power", "pt", 2, 2)
    with pytest.raises(ValueError, match="only_bounce=3 > bounces=2"):
        ref.ensure_reference(sc, 8, 8, spp=4, results_dir=tmp_path, integrator="pt", bounces=2, only_bounce=3)


def test_bias_parity_rule_keeps_a_measurably_biased_value_out():
    """``bias_parity_with``: the lower-relmse value is carried only when its |bias_pct| is at parity with the named
    value's (3 seeds each; Δ|bias| beyond 2 SE is a trail and drops it)."""
    from omegaconf import OmegaConf

    def df(bias_biased):
        rows = []
        for s, (rb, bb) in enumerate(zip([0.1, -0.2, 0.15], bias_biased)):
            rows.append({"status": "ok", "variant": "rad", "spp": 16, "pt.cv.mode": "rad", "relmse": 0.02 + 0.001 * s,
                         "bias_pct": rb})
            rows.append({"status": "ok", "variant": "b", "spp": 16, "pt.cv.mode": "biased_terminate",
                         "relmse": 0.01 + 0.001 * s, "bias_pct": bb})
        return pd.DataFrame(rows)

    step = OmegaConf.create({"carries_out": ["pt.cv.mode"], "carry_rules": {
        "pt.cv.mode": {"metric": "relmse", "spp": 16, "pick": "best", "bias_parity_with": "rad"}}})
    assert C.decide(df([-5.0, -5.2, -4.9]), step)["pt.cv.mode"]["value"] == "rad"  # measurably biased: out
    assert C.decide(df([0.3, -0.1, 0.2]), step)["pt.cv.mode"]["value"] == "biased_terminate"  # bias not measurable
    plain = OmegaConf.create({"carries_out": ["pt.cv.mode"], "carry_rules": {
        "pt.cv.mode": {"metric": "relmse", "spp": 16, "pick": "best"}}})
    assert C.decide(df([-5.0, -5.2, -4.9]), plain)["pt.cv.mode"]["value"] == "biased_terminate"


def test_undotted_knobs_split_table_rows():
    """Every declared knob without a dot in its key is a knob column (a camera_orbit sweep never merges rows)."""
    from ladder import tables
    from restirjax.knobs import registry

    assert set(tables.UNDOTTED_KNOBS) == {k for k in registry() if "." not in k}
    df = pd.DataFrame([{"variant": "v", "camera_orbit": x, "pt.bounces": 1} for x in (0.0, 1.0)])
    assert "camera_orbit" in tables.knob_columns(df)


def test_camera_orbit_is_a_traced_knob_and_home_frames_are_accumulated():
    """camera_orbit round-trips through configure (0, the static camera, is a value every row records); with it on, ``render`` accumulates
    the home frames (0 mod 16), whose image is the static camera's for a stateless integrator (vanilla: bit for
    bit the static render of the same frame indices)."""
    import numpy as np
    import jax.numpy as jnp

    from restirjax import knobs as K
    from restirjax import render as R
    from restirjax.scene.registry import load_scene

    c0 = K.configure("vanilla", {}, 8, 8)
    assert c0.effective["camera_orbit"] == 0.0
    c1 = K.configure("vanilla", {"camera_orbit": 1.0}, 8, 8)
    assert c1.effective["camera_orbit"] == 1.0 and float(c1.params.camera_orbit) == 1.0
    with pytest.raises(K.KnobError, match="camera_orbit"):
        K.configure("vanilla", {"camera_orbit": -1.0}, 8, 8)
    sc = load_scene("cornell_1al")
    moving = R.render(sc, c1.cfg, 3, warmup=5, params=c1.params, timing=False)
    sp = R.prepare(sc, c0.cfg)
    accel = R.build_accel(sp)
    acc = 0
    for f in (16, 32, 48):  # the home frames at and after warm-up 5
        _, L, _ = R.frame(c0.cfg, sp, accel, R.init_state(c0.cfg, sp), c0.params, jnp.uint32(f))
        acc = acc + np.asarray(L)
    np.testing.assert_array_equal(moving.image, (acc / 3).astype(np.float32))


def test_step50_plans_each_cache_variant_over_its_sweep_and_bdpt_once(make_cfg, tmp_path):
    """Step 50: bdpt and bdpt_cv_coarse do not consume bdpt.k_lvc (the cache is off): one run each; the three
    light-vertex-cache variants one per k_lvc."""
    _planned_counts(make_cfg, tmp_path, 50, "cornell_1al", {"bdpt": 1, "bdpt_lvc_cell": 3, "bdpt_lvc_scene": 3,
                                                             "bdpt_lvc_cell_cv": 3, "bdpt_cv_coarse": 1})


def test_step47_plans_suffix_reuse_over_k_suffix_and_off_once(make_cfg, tmp_path):
    """Step 47: restir_pt.k_suffix is inert with suffix reuse off (one run); the suffix variant one per k_suffix,
    and the rows record the switch."""
    runs = _planned_counts(make_cfg, tmp_path, 47, "cornell_3al", {"off": 1, "suffix": 2})
    kd = {(r.variant, r.knob_dict().get("restir_pt.k_suffix")): r.knob_dict() for r in runs}
    assert set(kd) == {("off", None), ("suffix", 1), ("suffix", 4)}
    assert kd[("suffix", 4)]["restir_pt.suffix_reuse"] is True and kd[("off", None)]["restir_pt.suffix_reuse"] is False


def test_variant_filter_prefers_labels_over_integrators(make_cfg, tmp_path):
    """``variant=`` names that are labels of the step select those labels only (step 50's five variants all have the
    integrator bdpt, and one of them is labelled bdpt); a name that is no label selects its integrator's variants."""
    pick = make_cfg("step=50", "scene=cornell_1al", "variant=[bdpt,bdpt_lvc_scene]", f"results_dir={tmp_path}")
    assert [v.label for v in runner.select_variants(pick)] == ["bdpt", "bdpt_lvc_scene"]
    by_integrator = make_cfg("step=49", "scene=cornell_1al", "variant=pt", f"results_dir={tmp_path}")
    assert [v.label for v in runner.select_variants(by_integrator)] == ["pt_power", "pt_canonical_40"]
