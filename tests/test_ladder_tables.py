"""Golden tests of the ladder's table formatter (ladder/tables.py): fixed frame -> exact Markdown."""
import math

import pandas as pd
import pytest

from ladder import tables


def _frame():
    # per scene and variant, err% of 3 seeds: chosen to give one parity, one win, one trail
    data = {
        "Cornell box, 1 area light": {"RTXDI": [2.10, 2.20, 2.24], "restir": [2.05, 2.15, 2.25]},
        "Sponza (proxy)": {"RTXDI": [7.00, 7.10, 7.14], "restir": [6.40, 6.50, 6.57]},
        "Cornell box, 3 area lights": {"RTXDI": [2.60, 2.61, 2.59], "restir": [3.50, 3.55, 3.60]},
    }
    rays = {"RTXDI": 10.0, "restir": 9.3}
    ms = {"RTXDI": 1.0, "restir": 2.0}
    rows = []
    for scene, vs in data.items():
        for v, errs in vs.items():
            for seed, e in enumerate(errs):
                for spp, f in ((4, 1.0), (16, 0.5)):
                    rows.append({"scene_label": scene, "variant": v, "spp": spp, "seed": seed, "err_pct": e * f,
                                 "rmse": 0.1 * e * f, "ms_per_frame": ms[v], "rays_traced_pct": rays[v] + 0.01 * seed,
                                 "mrays_per_s": 1.0 / ms[v], "status": "ok"})
    return pd.DataFrame(rows)


DELTA_X4 = """\
| Scene | RTXDI | restir | Δ vs RTXDI |
|---|---|---|---|
| Cornell box, 1 area light | 2.18 | 2.15 | −0.03 parity |
| Sponza (proxy) | 7.08 | 6.49 | −0.59 win |
| Cornell box, 3 area lights | 2.60 | 3.55 | +0.95 trail |
Net at x4: 1 win / 1 parity / 1 trail. Cumulative +0.33pp behind RTXDI on aggregate."""

RATIO_X4 = """\
| Scene_x4 | RTXDI | restir | restir / RTXDI |
|---|---|---|---|
| Cornell box, 1 area light | 10.01 | 9.31 | 0.93× |
| Sponza (proxy) | 10.01 | 9.31 | 0.93× |
| Cornell box, 3 area lights | 10.01 | 9.31 | 0.93× |"""

TIMING_X16 = """\
| Scene | Variant | ms | rmse | Mrays/s | Δ ms | Δ rmse |
|---|---|---|---|---|---|---|
| Cornell box, 1 area light | RTXDI | 1.00 | 0.1090 | 1.00 | — | — |
| Cornell box, 1 area light | restir | 2.00 | 0.1075 | 0.50 | +100.0% | −1.4% |
| Sponza (proxy) | RTXDI | 1.00 | 0.3540 | 1.00 | — | — |
| Sponza (proxy) | restir | 2.00 | 0.3245 | 0.50 | +100.0% | −8.3% |
| Cornell box, 3 area lights | RTXDI | 1.00 | 0.1300 | 1.00 | — | — |
| Cornell box, 3 area lights | restir | 2.00 | 0.1775 | 0.50 | +100.0% | +36.5% |"""

# budgets = the baseline's totals (spp · ms); restir costs 8 / 32 ms, so 4 ms is outside its curve and
# 16 ms is log-log halfway between x4 and x16: sqrt(2.15 · 1.075) = 1.52
EQUAL_TIME = """\
| Scene | budget ms | RTXDI err% | restir err% |
|---|---|---|---|
| Cornell box, 1 area light | 4.00 | 2.18 | — |
| Cornell box, 1 area light | 16.00 | 1.09 | 1.52 |
| Sponza (proxy) | 4.00 | 7.08 | — |
| Sponza (proxy) | 16.00 | 3.54 | 4.59 |
| Cornell box, 3 area lights | 4.00 | 2.60 | — |
| Cornell box, 3 area lights | 16.00 | 1.30 | 2.51 |"""


def test_delta_table_golden():
    assert tables.delta_table(_frame(), "err_pct", 4, "RTXDI") == DELTA_X4


def test_ratio_table_golden():
    assert tables.ratio_table(_frame(), "rays_traced_pct", 4, "RTXDI") == RATIO_X4


def test_timing_table_golden():
    assert tables.timing_table(_frame(), 16, "RTXDI") == TIMING_X16


def test_equal_time_table_golden():
    assert tables.equal_time_table(_frame(), "err_pct", "RTXDI") == EQUAL_TIME


def test_summary_line_is_the_notebooks():
    v = ["win"] * 6 + ["trail"]
    assert (tables.summary_line(4, v, -4.81, "RTXDI", "err_pct")
            == "Net at x4: 6 wins / 0 parities / 1 trail. Cumulative −4.81pp ahead of RTXDI on aggregate.")
    assert (tables.summary_line(16, ["parity"] * 2, 0.5, "power", "rmse")
            == "Net at x16: 0 wins / 2 parities / 0 trails. Cumulative +0.5000 behind power on aggregate.")


@pytest.mark.parametrize("delta,se,hib,expected", [
    (-0.3, 0.1, False, "win"), (0.3, 0.1, False, "trail"), (0.1, 0.1, False, "parity"),
    (0.3, 0.1, True, "win"), (-0.3, 0.1, True, "trail"), (0.0, 0.0, False, "parity"),
    (0.3, math.nan, False, "n/a"),
])
def test_verdict_rule(delta, se, hib, expected):
    assert tables.verdict_of(delta, se, hib) == expected


def test_psnr_higher_is_better_and_ratio_parity():
    d = _frame()
    d["psnr"] = 30.0 + d["err_pct"]  # restir lower psnr on 3AL -> trail there
    out = tables.delta_table(d, "psnr", 4, "RTXDI")
    assert "−0.59 trail" in out and "+0.95 win" in out and "−0.03 parity" in out
    d2 = d.copy()
    d2.loc[d2.variant == "restir", "rays_traced_pct"] = d2.loc[d2.variant == "RTXDI", "rays_traced_pct"].values
    assert "1.00× (parity)" in tables.ratio_table(d2, "rays_traced_pct", 4, "RTXDI")


def test_number_formatting_uses_unicode_minus():
    assert tables.fmt_delta(-0.031, "err_pct") == "−0.03"
    assert tables.fmt_delta(0.001, "err_pct") == "0.00"
    assert tables.fmt_ratio(0.934) == "0.93×"
    assert tables.fmt_pct_change(-27.04) == "−27.0%"


def test_tables_md_lists_skipped_variants_and_failures():
    d = _frame()
    d.loc[0, "status"] = "failed: 3 non-finite pixel values"
    meta = {"id": 1, "title": "Emissive samplers", "question": "q?", "baseline": "RTXDI",
            "kinds": ["metrics", "delta", "ratio", "timing", "equal_time"], "delta_metrics": ["err_pct"],
            "ratio_metrics": ["rays_traced_pct"], "skipped": [("light_bvh", "sampler 'light_bvh' not implemented")]}
    md = tables.render_tables_md(d, meta)
    assert md.startswith("# Step 01 — Emissive samplers\n")
    assert "- Skipped `light_bvh`: sampler 'light_bvh' not implemented." in md
    assert "FAILED run: Cornell box, 1 area light / RTXDI x4 seed 0: failed: 3 non-finite pixel values" in md
    assert "## err% at x4 (Δ vs RTXDI, pp)" in md and "Net at x16:" in md
    assert "## Equal time" in md and "## Timing at x16" in md


def test_parity_table_marks_agreement():
    from restirjax.knobs import configure

    a = configure("rtxdi_falcor", {}, 16, 16).effective
    b = configure("restir_2d", {}, 16, 16).effective
    t = tables.parity_table(a, b, "RTXDI default", "ours").splitlines()
    assert t[0] == "| Knob | RTXDI default | ours |"
    rows = {r.split(" | ")[0].strip("| "): r for r in t[2:]}
    assert rows["localLightCandidateCount"] == "| localLightCandidateCount | 24 | 8 |"
    assert rows["(cell pool) draws per pixel"] == "| (cell pool) draws per pixel | — | 16 |"
    assert rows["samplingRadius"] == "| samplingRadius | 30 | 30 ✓ |"
    assert rows["spatialIterations"] == "| spatialIterations | 5 | 1 |"
    assert rows["maxHistoryLength"] == "| maxHistoryLength | 20 | 5 |"
    assert rows["localLightSampling"] == "| localLightSampling | — | light_bvh |"  # falcor: presampled tiles
    assert len(t) == 2 + len(tables.parity_rows())


def test_knob_names_disambiguate_colliding_keys():
    from ladder.tables import knob_names

    assert knob_names(["pool.k_pool", "pool.bayer_n"]) == ["k_pool", "bayer_n"]
    assert knob_names(["pool.m_cap", "restir.m_cap", "pool.k_pre"]) == ["pool.m_cap", "restir.m_cap", "k_pre"]


def test_per_bounce_table_and_row_columns():
    from ladder.runner import pt_bounce_row

    stats = {"pt_rays_per_px_b0": 1.5, "pt_rays_per_px_b1": 0.5, "pt_alive_pct_b1": 40.0, "pt_rays_b0": 9.0,
             "pt_shadow_rays_per_px_b0": 1.0, "rays_per_px": 3.0}
    assert pt_bounce_row(stats) == {"rays_per_px_b0": 1.5, "rays_per_px_b1": 0.5, "alive_pct_b1": 40.0,
                                    "shadow_rays_per_px_b0": 1.0}
    assert pt_bounce_row({"rays_per_px": 2.0}) == {}  # not a pt row: no per-bounce columns
    rows = [{"scene_label": "S", "variant": "pt", "spp": 4, "seed": s, "pt.bounces": b, "rays_per_px": 2.0 + b,
             "rays_traced_pct": 50.0, "err_pct": 3.0 - b, "psnr": 20.0, "relmse": 0.5, "rays_per_px_b0": 1.5,
             "rays_per_px_b1": 0.5 * (b >= 1), "status": "ok"} for b in (1, 0) for s in range(2)]
    rows.append({"scene_label": "S", "variant": "vanilla", "spp": 4, "seed": 0, "err_pct": 9.0, "status": "ok"})
    assert tables.per_bounce_table(pd.DataFrame(rows), 4) == """\
| Scene | Variant | b | rays/px | rays% | err% | psnr | relmse | rays/px at x_1 / x_2 / … |
|---|---|---|---|---|---|---|---|---|
| S | pt | 0 | 2.000 | 50.00 | 3.00 | 20.00 | 0.5000 | 1.500 |
| S | pt | 1 | 3.000 | 50.00 | 2.00 | 20.00 | 0.5000 | 1.500 / 0.500 |"""
