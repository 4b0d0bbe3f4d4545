"""Process-level XLA settings: the one place where twsbr_jax touches the environment.

`import twsbr_jax` changes nothing. The command line, the benchmarks and the tests call
`configure()` before jax is imported; a library user who wants the same machine set-up calls it
too, first thing:

    import twsbr_jax as tw
    tw.configure()          # before `import jax` anywhere in the process
    import jax

What it sets (only where the user has not set the same flag in XLA_FLAGS):
- `--xla_force_host_platform_device_count=N`, N = the CPU cores this process may run on
  (`os.sched_getaffinity`, so `taskset -c 0` gives one device). XLA runs one host device on one
  core; sharded Monte Carlo and the tuner's robot split use every device.
- `--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=20000000`. XLA's CPU
  runtime launches every fused kernel of a loop body separately (some 0.3 us each; a closed-loop
  step is 80 kernels forward, 300 in reverse mode) except for while loops whose bytes accessed
  fall under this threshold (1 kB by default), which it compiles into one function. At 20 MB
  every rollout loop of up to some 500 robots per device is compiled that way (same results up to
  rounding; measured 1.7x faster forward at 256 robots, 4 to 8x faster one-robot forward,
  Jacobian and gradient for tuning). The option only exists on the CPU backend.
  The same flag carries `xla_cpu_disable_loop_unrolling`: LLVM's unrolling of the loops XLA emits
  was a third of XLA's own compile of a gradient. Measured on the AMD host (2026-12-22, the
  bench's value_and_grad of the tuning loss, 256 robots x 2000 steps, trace + lower + compile):
  7.15 -> 5.08 s (checkpoint 1), 9.51 -> 6.09 s (segments of 25), 9.78 -> 7.93 s (no
  checkpointing), 11.87 -> 10.94 s (realistic profile); the bench's forward pass ran at the same
  speed (48-53 M robot-steps/s either way) with every robot's metrics the same bit for bit, and
  gradients moved at float32 rounding (1.5e-7 relative), the order of the sums over robots.
- `--xla_cpu_prefer_vector_width=512` on an x86-64 CPU with AVX-512 (`avx512f` in
  /proc/cpuinfo): XLA:CPU's LLVM then vectorizes the batch axis 16 float32 lanes wide instead of
  8. Measured in separate processes, each beside the same work in hand-vectorized C
  (docs/performance.md, "Vector width, fused multiply-adds and fixed blocks"): JAX / C 0.57-0.59
  against 0.44-0.46 at XLA's default 256-bit width and 0.32-0.37 with FMAs off.
  FMAs are on (XLA lets LLVM contract a product and a sum into one fused multiply-add), and where
  LLVM contracts them depends on the shape of the loop around them. A sample's result stays
  independent of the chunk, the device count and the batch because every robot is computed by
  the same compiled code: the montecarlo programs run whole vectors (MIN_LOCAL_BATCH) and loop
  over blocks of ROBOT_BLOCK robots (twsbr_jax.montecarlo.programs). `--xla_cpu_max_isa=AVX`
  turns FMAs off (the bits then agree for any batch shape, at the speed above).

This module imports nothing from jax, so calling it cannot be too late by itself.
"""

from __future__ import annotations

import os
import platform
import sys

SMALL_LOOP_BYTES = 20_000_000
_DEVICE_FLAG = "xla_force_host_platform_device_count"
_BACKEND_FLAG = "xla_backend_extra_options"
_WIDTH_FLAG = "xla_cpu_prefer_vector_width"


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask), at least 1."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def has_avx512() -> bool:
    """Whether this is an x86-64 CPU with AVX-512 (Linux: `avx512f` among /proc/cpuinfo's flags)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " avx512f" in line for line in f)
    except OSError:
        return False


def xla_flags(existing: str = "", devices: int | None = None) -> str:
    """`existing` XLA_FLAGS plus this project's CPU settings, where the user set none."""
    flags = existing.split()
    if not any(_DEVICE_FLAG in f for f in flags):
        flags.append(f"--{_DEVICE_FLAG}={devices or usable_cores()}")
    if not any(_BACKEND_FLAG in f for f in flags):
        flags.append(f"--{_BACKEND_FLAG}=xla_cpu_small_while_loop_byte_threshold={SMALL_LOOP_BYTES},"
                     "xla_cpu_disable_loop_unrolling")
    if not any(_WIDTH_FLAG in f for f in flags) and has_avx512():
        flags.append(f"--{_WIDTH_FLAG}=512")  # 16 float32 lanes: the width the CPU has
    return " ".join(flags)


def configure(devices: int | None = None) -> None:
    """Set XLA_FLAGS for this process (and the processes it starts) before jax is imported.

    devices: host devices to expose (default: the usable cores). A flag the user already put in
    XLA_FLAGS wins. Raises RuntimeError if jax is already imported, since XLA reads the flags
    once, when jax initialises its backends: silently doing nothing would leave one device.
    """
    if "jax" in sys.modules:
        want = xla_flags(os.environ.get("XLA_FLAGS", ""), devices)
        if want == os.environ.get("XLA_FLAGS", ""):
            return  # already configured (e.g. by the command line before a library call)
        raise RuntimeError(
            "twsbr_jax.configure() must run before jax is imported (XLA reads XLA_FLAGS once); "
            "call it first thing, or set XLA_FLAGS yourself"
        )
    os.environ["XLA_FLAGS"] = xla_flags(os.environ.get("XLA_FLAGS", ""), devices)
