"""``python -m ladder [--list] [overrides...]``.

``python -m ladder`` alone is the default run, ``step=00 scene=cornell_1al``.  ``step=17`` (an int,
also ``00``, ``1``, ``00,01``) is rewritten to the config-group choice ``step=step_17`` before Hydra
parses it, so every other override still wins over the step file.
"""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path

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
        if not m or re.match(r"^\s*(glob|choice|range|interval|sort|shuffle|tag)\(", m.group(1)):
            continue  # a sweep function: Hydra expands it
        for name in re.split(r"[,\[\] ]+", m.group(1)):
            if name and name not in known:
                ids = ", ".join(k[5:] for k in sorted(known))
                return (f"ladder: config error: step={name[5:] if name.startswith('step_') else name!r} is not "
                        f"allowed: a defined step (configs/step/step_XX.yaml): {ids}")
    return ""


def app_exit_io() -> int:
    from .app import EXIT_IO

    return EXIT_IO


def _jobs(argv: list[str]) -> list[list[str]]:
    """Every job's overrides: one job, or each point of a ``-m`` sweep (Hydra's basic-sweeper expansion).
    Hydra's own keys (``hydra.*``, ``hydra/launcher=``) are left out: they do not reach the ladder config."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    ov = [a for a in argv if not a.startswith("-") and not re.match(r"^[+~]*hydra[./]", a)]
    if not ("-m" in argv or "--multirun" in argv):
        return [ov]
    parsed = OverridesParser.create().parse_overrides(ov)
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def prevalidate(argv: list[str]) -> tuple[int, str]:
    """Compose, validate and plan every job before any job starts (a sweep with one bad value renders
    nothing); a Hydra composition or type error becomes the one-line message.  Returns (exit code, message)
    or (0, '')."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf.errors import OmegaConfBaseException

    from . import runner, steps
    from .config import StepUnavailable, as_list, register_configs, validate

    try:
        jobs = _jobs(argv)
    except Exception as e:  # noqa: BLE001 - Hydra's override grammar
        return 2, f"ladder: config error: cannot parse the overrides: {str(e).splitlines()[0]}"
    register_configs()
    roots: list[str] = []
    for job in jobs:
        GlobalHydra.instance().clear()
        try:
            with initialize_config_dir(config_dir=str(steps.CONFIG_DIR), version_base="1.3"):
                cfg = compose("ladder", overrides=job)
            validate(cfg)
            plan = steps.plan_variants(cfg.step, runner.select_variants(cfg), True)
            if not plan.refusal:
                runner.plan_runs(cfg, [(s, s, None, []) for s in as_list(cfg.scene)], plan.run, warn=False)
        except LadderConfigError as e:
            return 2, f"ladder: config error: {e}" + (f" (job {' '.join(job)})" if len(jobs) > 1 else "")
        except StepUnavailable:
            continue  # reported by the job itself (exit 3, or counted in a multirun)
        except Exception as e:  # noqa: BLE001 - Hydra / OmegaConf composition and type errors
            cause = e
            while cause is not None and not isinstance(cause, OmegaConfBaseException):
                cause = cause.__cause__ or cause.__context__
            if cause is not None and getattr(cause, "full_key", None):
                val = getattr(cause, "value", None)
                why = str(cause).splitlines()[0]
                return 2, f"ladder: config error: {cause.full_key}={val!r} is not allowed: {why}"
            return 2, f"ladder: config error: {str(e).splitlines()[0]}"
        finally:
            GlobalHydra.instance().clear()
        roots.append(str(cfg.results_dir))
    for r in dict.fromkeys(roots):  # the results folder must be writable before a job creates anything in it
        try:
            root = Path(r).expanduser()
            root.mkdir(parents=True, exist_ok=True)
            probe = root / f".write-test-{os.getpid()}"
            probe.write_text("")
            probe.unlink()
        except OSError as e:
            return app_exit_io(), f"ladder: I/O error: results_dir={r!r} is not writable ({e.strerror or e})"
    return 0, ""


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
    code, msg = prevalidate(argv)
    if code:
        print(msg, file=sys.stderr)
        sys.exit(code)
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
