import os
import subprocess
import sys


def _run(code, **env):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, **env})
    assert out.returncode == 0, out.stderr
    return out


def test_import_sets_the_cpu_flag_and_keeps_user_flags():
    code = "import mjx_visuomotor, os; print(os.environ['XLA_FLAGS'])"
    assert "--xla_cpu_use_fusion_emitters=false" in _run(code, XLA_FLAGS="").stdout
    kept = _run(code, XLA_FLAGS="--xla_cpu_use_fusion_emitters=true --foo=1").stdout
    assert "--xla_cpu_use_fusion_emitters=true" in kept and "=false" not in kept


def test_warns_when_the_backend_started_first():
    out = _run("import jax; jax.numpy.zeros(1); import mjx_visuomotor", XLA_FLAGS="")
    assert "cannot take effect" in out.stderr
