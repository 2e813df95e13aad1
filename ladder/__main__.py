"""``python -m ladder [--list] [overrides...]``.

``python -m ladder`` alone is the default run, ``step=00 scene=cornell_1al``.  ``step=17`` (an int,
also ``00``, ``1``, ``00,01``) is rewritten to the config-group choice ``step=step_17`` before Hydra
parses it, so every other override still wins over the step file.
"""
from __future__ import annotations

import sys

from .config import LadderConfigError, check_output_overrides, has_override, normalize_overrides

DEFAULT_RUN = ["step=step_00", "scene=cornell_1al"]


def _insert_near_overrides(argv: list[str], extra: list[str]) -> list[str]:
    # keep positional overrides contiguous: argparse rejects overrides split by a flag
    for i, a in enumerate(argv):
        if "=" in a and not a.startswith("-"):
            return argv[:i] + extra + argv[i:]
    return argv + extra


def _check_steps(argv: list[str]) -> str:
    """'' or a message naming an undefined step (before Hydra's own, less helpful, error)."""
    import re

    from .steps import step_files

    known = {p.stem for p in step_files()}
    for a in argv:
        m = re.match(r"^(?:\+\+|\+)?step=(.*)$", a)
        if not m or not re.fullmatch(r"[\w,\[\] ]+", m.group(1)):
            continue
        for name in re.split(r"[,\[\] ]+", m.group(1)):
            if name and name not in known:
                ids = ", ".join(k[5:] for k in sorted(known))
                return (f"ladder: config error: step={name[5:] if name.startswith('step_') else name!r} is not "
                        f"allowed: a defined step (configs/step/step_XX.yaml): {ids}")
    return ""


def main(argv: list[str] | None = None) -> int | None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--list" in argv:
        from .steps import format_step_list, list_steps

        print(format_step_list(list_steps()))
        return 0
    argv = normalize_overrides(argv)
    if not has_override(argv, "step"):
        argv = _insert_near_overrides(argv, [o for o in DEFAULT_RUN if not has_override(argv, o.split("=")[0])])
    msg = _check_steps(argv)
    if not msg:
        try:
            check_output_overrides(argv)  # before Hydra creates any output folder
        except LadderConfigError as e:
            msg = f"ladder: config error: {e}"
    if msg:
        print(msg, file=sys.stderr)
        sys.exit(2)
    from hydra.core.global_hydra import GlobalHydra

    from . import app as app_mod

    GlobalHydra.instance().clear()
    app_mod.state.update(job_started=False, refused=0, failed=0)
    old = sys.argv
    sys.argv = [old[0] if old else "ladder"] + argv
    try:
        out = app_mod.app()
        # a multirun (basic launcher: jobs in this process) reports refused / failed jobs in its exit code
        if app_mod.state["refused"]:
            sys.exit(app_mod.EXIT_UNAVAILABLE)
        if app_mod.state["failed"]:
            sys.exit(app_mod.EXIT_FAILED_RUNS)
        return out
    except SystemExit as e:
        # Hydra exits 1 on composition errors (type errors name the key and value): a config error
        if e.code == 1 and not app_mod.state["job_started"]:
            sys.exit(app_mod.EXIT_CONFIG)
        raise
    finally:
        sys.argv = old


if __name__ == "__main__":
    main()
