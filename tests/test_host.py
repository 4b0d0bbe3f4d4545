"""Process-level settings and packaging: import changes nothing, `configure` is the one switch
(respecting CPU affinity and the user's own flags), nothing turns x64 on behind the caller's
back, and the wheel installs nothing under a generic top-level name."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _py(code: str, env_extra: dict | None = None, drop_flags: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if drop_flags:
        env.pop("XLA_FLAGS", None)  # this test process's own configure() set it
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)


def test_import_changes_no_global_state():
    r = _py("import os, twsbr_jax, jax; print(os.environ.get('XLA_FLAGS'), jax.config.jax_enable_x64)")
    assert r.stdout.split() == ["None", "False"], r.stderr
    # negative control: the check sees configure()'s flags when it is called
    r = _py("import os, twsbr_jax; twsbr_jax.configure(); import jax; print(os.environ.get('XLA_FLAGS'))")
    assert "xla_force_host_platform_device_count" in r.stdout, r.stderr


@pytest.mark.slow
def test_configure_follows_cpu_affinity_and_the_users_flags():
    one_core = "import os; os.sched_setaffinity(0, {0}); import twsbr_jax; twsbr_jax.configure(); import jax; print(len(jax.devices()))"
    r = _py(one_core)
    assert r.stdout.strip() == "1", r.stderr  # like `taskset -c 0`
    r = _py(one_core, {"XLA_FLAGS": "--xla_force_host_platform_device_count=3"})
    assert r.stdout.strip() == "3", r.stderr  # the user's own flag wins
    r = _py("import twsbr_jax, jax; twsbr_jax.configure()")
    assert r.returncode != 0 and "must run before jax is imported" in r.stderr


def test_512_bit_vectors_on_avx512_cpus_unless_the_user_sets_the_width(monkeypatch):
    """configure asks XLA:CPU for 512-bit vectors on an x86-64 CPU with AVX-512 only, and a
    user's own --xla_cpu_prefer_vector_width wins. No ISA cap: FMAs stay on (the montecarlo
    programs' fixed blocks keep the bits independent of the batch: test_hardware.py)."""
    import platform

    from twsbr_jax import host

    monkeypatch.setattr(host, "has_avx512", lambda: True)
    assert "--xla_cpu_prefer_vector_width=512" in host.xla_flags("").split()
    assert "xla_cpu_max_isa" not in host.xla_flags("")
    mine = host.xla_flags("--xla_cpu_prefer_vector_width=256").split()
    assert "--xla_cpu_prefer_vector_width=256" in mine and "--xla_cpu_prefer_vector_width=512" not in mine
    monkeypatch.setattr(host, "has_avx512", lambda: False)
    assert "xla_cpu_prefer_vector_width" not in host.xla_flags("")  # negative control: no AVX-512
    monkeypatch.undo()
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    assert not host.has_avx512()  # other architectures never


@pytest.mark.slow
def test_float64_is_asked_for_never_switched_on():
    code = ("import twsbr_jax as tw, jax.numpy as jnp\n"
            "try:\n    tw.make_setup(dtype=jnp.float64)\nexcept ValueError as e:\n    print('setup:', e)\n"
            "from twsbr_jax.tuning.problem import Problem, ProblemSpec\n"
            "try:\n    Problem(ProblemSpec(objective='nominal', duration=0.5))\nexcept ValueError as e:\n    print('problem:', e)\n"
            "import jax; print('x64', jax.config.jax_enable_x64)")
    r = _py(code)
    assert "setup: dtype float64 needs jax.config.update('jax_enable_x64', True) first" in r.stdout, r.stderr
    assert "problem: a float64 tuning problem" in r.stdout and "x64 False" in r.stdout, r.stdout + r.stderr


@pytest.mark.slow
def test_wheel_installs_only_the_twsbr_jax_package(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(ROOT), "-w", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    (wheel,) = tmp_path.glob("twsbr_jax-*.whl")
    tops = {n.split("/")[0] for n in zipfile.ZipFile(wheel).namelist()}
    assert tops == {"twsbr_jax", "twsbr_jax-0.1.0.dist-info"}, tops
    names = set(zipfile.ZipFile(wheel).namelist())
    for must in ("twsbr_jax/tuning/problem.py", "twsbr_jax/benchmarks/suite.py", "twsbr_jax/data/tuned_paper.json",
                 "twsbr_jax/data/tuned_paper_realistic.json",
                 "twsbr_jax/tuning/methods/trf.py", "twsbr_jax/benchmarks/native_sim.c"):
        assert must in names
