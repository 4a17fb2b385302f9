"""Shared fixtures: environments are built once per session (MJX compiles are the slow part)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import jax
import pytest

from mjx_visuomotor.sim import env as envm


@pytest.fixture(scope="session")
def c_env():
    e = envm.make_env(envm.EnvConfig(backend="mujoco"))
    yield e
    e.close()


@pytest.fixture(scope="session")
def mjx_env():
    return envm.make_env(envm.EnvConfig(backend="mjx"))


@pytest.fixture
def key():
    return jax.random.PRNGKey(0)
