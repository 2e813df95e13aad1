"""Compare the run records of two results folders, run by run (e.g. before / after a refactor).

    python tools/compare_runs.py OLD_RESULTS NEW_RESULTS [--steps 02,03,09]

Runs are matched by (step, scene_used, variant, spp, seed).  For each pair it reports whether the
metrics are bit-identical (err%, art5, rmse, relmse, psnr, flip, bias%, rays, shadow rays), whether the
first-seed EXR images are bit-identical, and which recorded knob columns changed value (a label change:
the same image under a corrected row).  Exit 0 always; the summary is the output.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

METRICS = ("err_pct", "art5", "rmse", "relmse", "psnr", "flip", "bias_pct", "rays", "shadow_rays", "vis_queries")


def load(root: Path, step: str) -> dict:
    out = {}
    for p in sorted((root / f"step_{step}" / "runs").glob("*.json")):
        r = json.loads(p.read_text())
        out[(r["scene_used"], r["variant"], r["spp"], r["seed"])] = (r, p.with_suffix(".exr"))
    return out


def _img(path: Path):
    if not path.exists():
        return None
    from restirjax.io import read_exr

    return read_exr(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--steps", default="02,03,09")
    a = ap.parse_args(argv)
    for step in a.steps.split(","):
        old, new = load(Path(a.old), step), load(Path(a.new), step)
        both = sorted(set(old) & set(new))
        print(f"## step {step}: {len(old)} old runs, {len(new)} new runs, {len(both)} matched")
        same_m = same_i = n_img = 0
        diff_m = defaultdict(list)
        relabel = defaultdict(set)
        for key in both:
            (ro, eo), (rn, en) = old[key], new[key]
            if all((ro.get(m) == rn.get(m)) or (ro.get(m) != ro.get(m) and rn.get(m) != rn.get(m)) for m in METRICS):
                same_m += 1
            else:
                diff_m[key[1]].append(key)
            io, inn = _img(eo), _img(en)
            if io is not None and inn is not None:
                n_img += 1
                same_i += int(np.array_equal(io, inn))
            for c in sorted(set(ro) | set(rn)):
                if "." in c and not c.startswith("accel.") and ro.get(c) != rn.get(c):
                    relabel[(key[1], c)].add((ro.get(c, "—"), rn.get(c, "—")))
            if ro.get("sampler") != rn.get("sampler"):
                relabel[(key[1], "sampler")].add((ro.get("sampler"), rn.get("sampler")))
        print(f"- metrics bit-identical: {same_m} / {len(both)}; first-seed images bit-identical: {same_i} / {n_img}")
        for v, keys in diff_m.items():
            print(f"- metrics differ: {v}: {len(keys)} runs, e.g. {keys[0]}")
        for v in sorted({v for v, _c in relabel}):
            changed, dropped, added = [], [], []
            for (vv, c), vals in sorted(relabel.items()):
                if vv != v:
                    continue
                olds, news = {o for o, _n in vals}, {n for _o, n in vals}
                if news == {"—"}:
                    dropped.append(c)
                elif olds == {"—"}:
                    added.append(f"{c}={'/'.join(map(str, sorted(news, key=str)))}")
                else:
                    changed.append(f"`{c}` " + "; ".join(f"{o} -> {n}" for o, n in sorted(vals, key=str)[:3]))
            if changed:
                print(f"- {v}: relabelled (same image, corrected value): " + ", ".join(changed))
            if dropped:
                print(f"- {v}: no longer recorded (the integrator does not consume them): {', '.join(dropped)}")
            if added:
                print(f"- {v}: newly recorded (effective values): {', '.join(added)}")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
