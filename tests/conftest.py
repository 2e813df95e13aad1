"""Shared test settings: the statistical tests' false-alarm rate, and where tests write.

Statistical tests
-----------------
Every statistical test of the suite (Z-, t- and chi-square tests of an estimator against an
independent truth) rejects its null hypothesis at ``ALPHA``: the probability that it fails although
the code is right.  A test that makes several comparisons corrects them (Sidak) to ``ALPHA`` for
the family, or counts each comparison on its own.  Tests import it: ``from conftest import ALPHA``.
A test marked ``@pytest.mark.stat(n)`` makes ``n`` such tests (each at ``ALPHA``); the summary line
at the end of a run adds them up over the tests that ran.  Seeds are fixed, so a run repeats the
same outcome; the rate is that of a seed change or of a code change that reshuffles random streams.

Suite-level false-alarm rate, union bound (number of statistical tests x ALPHA), at ALPHA = 0.01:
the run's summary line counts the ``stat`` marks of the tests that ran (the full suite on 2026-12-25: 140
tests x 0.01 = 1.4, a vacuous bound on the chance of any false alarm; 1.4 is the expected number of false alarms
after a change of seeds or of the stream layout).  The estimator files test_bsdf, test_envmap, test_vanilla,
test_samplers, test_reference, test_restir, test_viscache_render, test_restir_pt and the path tracer's test_pt*
files carry the marks.

0.01 is the rate the tests were written for; a smaller ALPHA would lower the suite-level rate but
widen every acceptance band (less power to see a real bias) and make the power tests below harder
to pass.

Not counted: the power tests, which must *reject* (the bias of ``off`` mode, the writer-pdf sign,
restir_3d beating restir_2d on cornell_32pl) or show equivalence (the TOST of test_pool_equivalence):
their false failure is a miss, whose probability is one minus their power, not ``ALPHA``.

Where tests write
-----------------
References (``$RESTIRJAX_RESULTS``), BVH caches (``$RESTIRJAX_CACHE``) and ladder results go to a
temporary folder of the session (pytest's basetemp, shared by the xdist workers) unless the variables
are already set, so a test run writes nothing into the checkout or the user's ~/.cache.  Tests that
write results take ``tmp_path`` (e.g. the ``results_dir`` fixture) on top of this.
"""
import gc
import os
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_ASSETS = ROOT.parent / "shared" / "assets"

ALPHA = 0.01  # per-test false-alarm rate of every statistical test (see above)

os.environ.setdefault("RESTIRJAX_ASSETS", str(SHARED_ASSETS))


def _session_tmp(config) -> Path:
    """The session's temporary folder: one for the controller and all xdist workers."""
    worker = getattr(config, "workerinput", None)
    if worker is not None and worker.get("restirjax_tmp"):
        return Path(worker["restirjax_tmp"])
    base = config._tmp_path_factory.getbasetemp() if hasattr(config, "_tmp_path_factory") else None
    return Path(base) if base is not None else Path(tempfile.mkdtemp(prefix="restirjax-tests-"))


_STAT_TESTS = [0]  # statistical tests run (this process; on the xdist controller: all workers')


@pytest.hookimpl(trylast=True)  # after the tmp_path plugin has set up the session's basetemp
def pytest_configure(config):
    config.addinivalue_line("markers", "stat(n): the test makes n statistical tests, each at false-alarm rate ALPHA")
    tmp = _session_tmp(config)
    config._restirjax_tmp = tmp
    os.environ.setdefault("RESTIRJAX_RESULTS", str(tmp / "results"))
    os.environ.setdefault("RESTIRJAX_CACHE", str(tmp / "cache"))


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):  # xdist controller: the workers share the controller's folder
    node.workerinput["restirjax_tmp"] = str(node.config._restirjax_tmp)


def pytest_report_header(config):
    return [f"statistical tests: ALPHA = {ALPHA} each (tests/conftest.py); writes under "
            f"RESTIRJAX_RESULTS={os.environ['RESTIRJAX_RESULTS']}, RESTIRJAX_CACHE={os.environ['RESTIRJAX_CACHE']}"]


def pytest_runtest_setup(item):
    m = item.get_closest_marker("stat")
    if m is not None:
        item.user_properties.append(("stat_tests", int(m.args[0]) if m.args else 1))


def pytest_runtest_logreport(report):
    if report.when == "call" and report.outcome != "skipped":
        _STAT_TESTS[0] += sum(v for k, v in report.user_properties if k == "stat_tests")


def pytest_terminal_summary(terminalreporter):
    n = _STAT_TESTS[0]
    if n:
        terminalreporter.write_line(f"statistical tests run: {n} at ALPHA = {ALPHA} each; expected false alarms "
                                    f"{n * ALPHA:.2f}, chance of any <= {min(1.0, n * ALPHA):.2f} (union bound)")


@pytest.fixture(scope="session")
def assets_dir():
    return Path(os.environ["RESTIRJAX_ASSETS"])


@pytest.fixture
def results_dir(tmp_path):
    return tmp_path / "results"


@pytest.fixture
def no_render(monkeypatch):
    """Fail the test if anything renders, builds a reference or an acceleration structure (for checks that
    must reject bad input before any rendering)."""
    import restirjax.accel
    import restirjax.reference
    import restirjax.render

    def boom(*a, **k):
        raise AssertionError("rendered before validation finished")

    for mod, name in ((restirjax.render, "render"), (restirjax.reference, "ensure_reference"),
                      (restirjax.accel, "build_accel")):
        monkeypatch.setattr(mod, name, boom)


@pytest.fixture
def make_cfg():
    """Compose the ladder's config through Hydra's compose API (overrides in the ladder's ``step=17`` form)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from ladder import config as lc
    from ladder import steps
    from ladder.config import normalize_overrides

    lc.register_configs()

    def _compose(*overrides):
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(steps.CONFIG_DIR), version_base="1.3"):
            return compose("ladder", overrides=normalize_overrides(list(overrides)))

    yield _compose
    GlobalHydra.instance().clear()


# Compiled code: XLA:CPU maps each compiled executable's code into the process (a few mappings per fusion), and jit
# caches keep every executable alive.  A 2-core CI run puts ~620 tests with thousands of programs into each xdist
# worker; the 2026-12-22 rehearsal's worker ran out (LLVM "Cannot allocate memory" while compiling, late in the
# run) with vm.max_map_count = 65530.  So after any test that leaves the process near the limit (or holding much
# memory), the jit caches are dropped: a later test recompiles what it needs, and tests that count compilations
# measure within themselves.  Hysteresis: after a drop the thresholds rise above what is left, so memory that is
# not compiled code never makes every test drop the caches.
def _maps_limit() -> int:
    try:
        return int(0.6 * int(Path("/proc/sys/vm/max_map_count").read_text()))
    except (OSError, ValueError):
        return 1 << 30


_LIMITS = {"maps": _maps_limit(), "rss": (4 << 30) // os.sysconf("SC_PAGE_SIZE")}


def _usage() -> tuple[int, int] | None:
    """(memory mappings, resident pages) of this process; None where /proc is not there."""
    try:
        with open("/proc/self/maps", "rb") as f:
            n_maps = sum(1 for _ in f)
        return n_maps, int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, ValueError, IndexError):
        return None


@pytest.fixture(autouse=True)
def _release_compiled_code():
    yield
    u = _usage()
    if u is None or (u[0] <= _LIMITS["maps"] and u[1] <= _LIMITS["rss"]):
        return
    import jax

    jax.clear_caches()
    gc.collect()
    after = _usage() or u
    _LIMITS["maps"] = max(_LIMITS["maps"], after[0] + 5000)
    _LIMITS["rss"] = max(_LIMITS["rss"], after[1] + (1 << 30) // os.sysconf("SC_PAGE_SIZE"))
