"""Shared fixtures. Trained artefacts are made once per session and shared by every module: the smoke baseline
(through the command line, as README's example does), a smoke meta-training on it, and a slice of the smoke
study on it. Environments are built once per session (MJX compiles are the slow part).

The persistent XLA compile cache is a fresh folder per session, so a run here costs what it costs in CI, where
no cache exists (`.ci/run`); xdist workers and the subprocesses a test starts share it.
"""

import dataclasses
import importlib.util
import os
import pathlib
import tempfile


def _choose_gl_platform() -> None:
    """MUJOCO_GL as the package picks it (`render.platform.gl_backend`: EGL, else OSMesa), set before mujoco is
    imported (mujoco.Renderer reads it once) and inherited by xdist's workers. The module is loaded from its file:
    importing the package would import mujoco first. With neither platform working EGL stays, and the rendering
    tests fail with the install hint."""
    if os.environ.get("MUJOCO_GL"):
        return
    path = pathlib.Path(__file__).resolve().parents[1] / "mjx_visuomotor" / "render" / "platform.py"
    spec = importlib.util.spec_from_file_location("_mjxv_gl_platform", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    try:
        module.gl_backend()  # sets MUJOCO_GL to the platform that works
    except RuntimeError:
        os.environ["MUJOCO_GL"] = "egl"


_choose_gl_platform()
if "PYTEST_XDIST_WORKER" not in os.environ:  # xdist's workers inherit the controller's folder: one cache for all
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="mjxv-tests-jax-cache-")
    # every compile is cached, not only those over JAX's 1 s default: the CLI tests' subprocesses compile the
    # session's smoke functions again, each a fraction of a second
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    # The tests check behaviour, not speed, and most of their time is XLA compiling small programs: LLVM's
    # optimisation level 0 halves it (test_meta + test_nets + test_policy: 91 s -> 49 s on 2 cores). The
    # package's own flags are still added on import (`_xla.apply`). Set MJXV_TEST_XLA_OPT to another level to test
    # at it (e.g. 3, XLA's default).
    _opt = f"--xla_backend_optimization_level={os.environ.get('MJXV_TEST_XLA_OPT', '0')}"
    if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_opt}".strip()

import jax  # noqa: E402
import pytest  # noqa: E402

from mjx_visuomotor import cli, presets  # noqa: E402
from mjx_visuomotor.sim import env as envm  # noqa: E402

# What `mjxv train-baseline --preset smoke --eval-episodes 2` trains: the session's baseline.
SMOKE_RUN_FLAGS = ["--preset", "smoke", "--eval-episodes", "2", "--no-progress", "--workers", "1"]
SMOKE = presets.baseline("smoke", eval_episodes=2, render_workers=1)


def study_slice():
    """A slice of the smoke study on the session's baseline: camera 1, N = 1, one seed, 2 closed-loop episodes, and
    beside each the same 2 with the external images shuffled between them (the view control)."""
    cfg = presets.study("smoke", train=SMOKE, episodes=(1,), seeds=1, zero_shot_episodes=2,
                        controls=("external_0:shuffled",))
    return dataclasses.replace(cfg, adapt=dataclasses.replace(cfg.adapt, eval_episodes=2))


@pytest.fixture(scope="session")
def c_env():
    e = envm.make_env(envm.EnvConfig(backend="mujoco"))
    yield e
    e.close()


MJX_BATCH = envm.CPU_MJX_CHUNK  # every test on `mjx_env` steps this one batch shape: one compile (~45 s) for all


@pytest.fixture(scope="session")
def mjx_env():
    """The MJX env; its tests run batches of `MJX_BATCH` environments (another shape compiles again)."""
    return envm.make_env(envm.EnvConfig(backend="mjx"))


@pytest.fixture
def key():
    return jax.random.PRNGKey(0)


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """The smoke baseline trained through the command line (2 rounds; < 1 min on 2 cores)."""
    root = tmp_path_factory.mktemp("baseline") / "smoke"
    assert cli.main(["train-baseline", *SMOKE_RUN_FLAGS, "--out", str(root)]) == 0
    return root


def meta_run_flags(baseline) -> list[str]:
    """`mjxv meta-train` of the session's meta run: the smoke preset for 12 meta-steps, a checkpoint every 2."""
    return ["meta-train", "--baseline", str(baseline), "--preset", "smoke", "--meta-steps", "12", "--eval-every", "2",
            "--no-progress", "--workers", "1"]


@pytest.fixture(scope="session")
def meta_run(smoke_run):
    """The smoke meta-training (leave one out, camera 1 held out) on the session's baseline."""
    out = smoke_run.parent / "meta-smoke"
    assert cli.main([*meta_run_flags(smoke_run), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def study_run(smoke_run):
    """`study_slice()` run to the end on the session's baseline."""
    from mjx_visuomotor.app.study import reproduce

    out = smoke_run.parent / "study"
    reproduce.reproduce(study_slice(), out, baseline=smoke_run, progress=False, log=None)
    return out


# fixture -> the xdist group of the tests that use it (the first that matches)
GROUPS = (("meta_run", "meta"), ("study_run", "study"), ("smoke_run", "smoke"), ("mjx_env", "mjx"))


def pytest_collection_modifyitems(config, items):
    """Under `pytest -n 2` (README's test command) the tests on one trained artefact run on one worker, in collection
    order, so it is trained once there and the tests that change its folder run in a fixed order: the meta run's
    tests in one group, the study slice's in another, the tests on the baseline alone in a third (each worker
    trains its own baseline, 20-30 s, in its own temporary folder: no two processes touch a run folder). The tests
    on the session's MJX env share a worker too: its compiles are the slow part, made once there. The other tests
    spread over both workers (XLA compiles are single-threaded, so two run side by side)."""
    for item in items:
        names = getattr(item, "fixturenames", ())
        group = next((g for name, g in GROUPS if name in names), None)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


def wilson_reference(k: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval computed independently of the package (scipy)."""
    from scipy import stats

    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def assert_wilson(rate: float, lo: float, hi: float, n: int) -> None:
    """A stored rate over n trials and its interval are the Wilson interval of round(rate * n) successes."""
    import numpy as np

    k = round(rate * n)
    assert abs(k - rate * n) < 1e-6, (rate, n)
    np.testing.assert_allclose((lo, hi), wilson_reference(k, n), atol=1e-6)  # z = 1.959964 vs scipy's exact
