"""How many programs one `twsbr` command compiles, and how long XLA takes for them.

Outside a jitted program, jax.numpy runs one operation at a time, and XLA compiles each new
(operation, shape, dtype) once per process (some 30-40 ms each on a 2-core host). This runs one
command in this process with a listener on JAX's compile event (`jax.monitoring`) and reports
the programs by name: the single operations (`jit(multiply)`, ...) against the command's own
programs (the rollout, the sweep, the tuner's step).

    python -m benchmarks.compile_count simulate --scenario figure8 --no-plots --out /tmp/run
    python -m benchmarks.compile_count tune --scenario setpoint --objective cvar --samples 32 \\
        --val-samples 32 --iterations 2 --no-plots --out /tmp/tune

prints the wall time, the number of compiles and their seconds, split into single operations
and the rest, then the ten programs that took longest (docs/performance.md, "Eager operations
compile too").
"""

from __future__ import annotations

import collections
import re
import sys
import time

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


def is_single_operation(fun_name: str) -> bool:
    """A program that eager jax.numpy / jax.lax compiles for one operation (`jit(multiply)`)."""
    import jax

    m = re.fullmatch(r"jit\((\w+)\)", fun_name or "")
    return bool(m) and (hasattr(jax.numpy, m.group(1)) or hasattr(jax.lax, m.group(1)))


def main(argv: list[str]) -> int:
    import twsbr_jax

    twsbr_jax.configure()
    from jax import monitoring

    from twsbr_jax.cli.main import main as twsbr

    seconds: dict[str, float] = collections.defaultdict(float)
    counts: collections.Counter = collections.Counter()

    def listen(event, duration, **kw):
        if event == COMPILE_EVENT:
            name = kw.get("fun_name") or "?"
            seconds[name] += duration
            counts[name] += 1

    monitoring.register_event_duration_secs_listener(listen)
    t0 = time.perf_counter()
    status = twsbr(argv)
    wall = time.perf_counter() - t0
    single = [n for n in counts if is_single_operation(n)]
    rest = [n for n in counts if n not in single]
    print(f"twsbr {' '.join(argv)}: exit status {status}, {wall:.2f} s")
    for label, names in (("single operations", single), ("the command's programs", rest)):
        print(f"  {label}: {sum(counts[n] for n in names)} compiles, {sum(seconds[n] for n in names):.2f} s")
    print("  longest:")
    for n in sorted(counts, key=lambda n: -seconds[n])[:10]:
        print(f"    {seconds[n]:6.2f} s  {counts[n]:3d} x {n}")
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
