"""Adam variants against its early stop on the cvar benchmark problem (docs/tuning.md, "Adam stays
the robust default"). None of them is part of the package: they were measured and not kept.

    python -m benchmarks.adam_variants [--problem bench|realistic] [--iterations 150]

Variants, each a run of `tune(problem, ..., patience=15)` from the default gains:
- `adam`: the package's Adam (cosine decay from the peak learning rate);
- `warmup:W`: a linear learning-rate warm-up over W iterations before the cosine decay
  (`optax.warmup_cosine_decay_schedule`);
- `backtrack:R`: a step whose training loss more than doubles is halved, from the last accepted
  point, keeping Adam's moments, and the rate is halved for the steps after it; each accepted
  step multiplies the rate by R (at most back to 1).
`--lr` sets the peak learning rate of all of them. `bench` is tuning_vs_cmaes.py's cvar problem
(20 s, 2 ms, 64 robots with 12 corners, 128 held out, float32); `realistic` runs the command
line's `tune --objective cvar --hardware realistic --uncertainty 0.2 --samples 64 --val-samples
128 --seed 0` with the variant in place of Adam (patience 30). Prints, per variant, the best
validation cost, its wall time and the first training losses. 1-3 minutes per variant.

docs/tuning.md's figures were measured with XLA's loop unrolling on, as `configure()` set it
before 2026-12-22; `XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=20000000`
reproduces them. With the current flags the paths move at rounding level and so end elsewhere
(`backtrack:1`: 6.01e-5 instead of 4.57e-5; `adam`: the same early stop at 3.961e-4).

The variants replace `make_method` in `tuning.optimize` for the length of their run (the
package has no seam for a method from outside, and these are not worth one).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile

from twsbr_jax.host import configure

configure()  # before jax is imported: this script is a process of its own

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from twsbr_jax.tuning import optimize  # noqa: E402
from twsbr_jax.tuning.methods import first_order  # noqa: E402
from twsbr_jax.tuning.problem import Problem, ProblemSpec  # noqa: E402

BENCH = dict(objective="cvar", samples=64, val_samples=128, uncertainty=0.2, corners=12, dtype="float32",
             duration=20.0, dt=2e-3, save_every=5)


class _Variant(first_order.Adam):
    """Adam with a warm-up schedule or host-side backtracking; otherwise the package's Adam."""

    def __init__(self, problem, iterations, lr=0.3, clip=1.0, warmup=0, recover=None):
        sched = (optax.warmup_cosine_decay_schedule(0.0, lr, warmup, max(iterations, 1), end_value=0.05 * lr)
                 if warmup else optax.cosine_decay_schedule(lr, max(iterations, 1), alpha=0.05))
        self._vg = problem.loss_value_and_grad
        first_order._Optax.__init__(self, problem, self.optimizer(sched, clip),
                                    ("adam-variant", iterations, lr, clip, warmup))
        self.recover, self.scale, self.accepted = recover, 1.0, None  # accepted: (z, training loss)

    def update(self, z, state, scale):
        logv, g = self._vg(z)
        upd, state = self.opt.update(g, state, z)
        return optax.apply_updates(z, jax.tree.map(lambda u: u * scale, upd)), state, jnp.exp(logv), \
            jnp.linalg.norm(g), 1

    def warmup(self, st):
        jax.block_until_ready(self._step(st["z"], st["state"], jnp.asarray(1.0, self.pr.dtype)))

    def step(self, st):
        z0 = st["z"]
        z, state, v, gn, _ = self._step(z0, st["state"], jnp.asarray(self.scale, self.pr.dtype))
        v = float(v)
        info = dict(z=np.asarray(z0), loss=v, grad_norm=float(gn), done=False, evals=self.pr.n_train,
                    z_next=np.asarray(z))
        if self.recover is not None and self.accepted is not None and not v <= 2.0 * self.accepted[1]:
            self.scale *= 0.5  # z0 went too far: half way back from the last accepted point
            z_back = self.accepted[0] + 0.5 * (z0 - self.accepted[0])
            info["z_next"] = np.asarray(z_back)
            return {"z": z_back, "state": st["state"]}, info
        if self.recover is not None:
            self.accepted = (z0, v)
            self.scale = min(1.0, self.scale * self.recover)
        return {"z": z, "state": first_order._strong(state)}, info


@contextlib.contextmanager
def _adam_replaced_by(kind: str, arg: float):
    original = optimize.make_method

    def make(name, problem, iterations, seed=0, **kw):
        if name != "adam" or kind == "adam":
            return original(name, problem, iterations, seed=seed, **kw)
        lr = kw.get("lr", 0.3)
        if kind == "warmup":
            return _Variant(problem, iterations, lr=lr, warmup=int(arg))
        return _Variant(problem, iterations, lr=lr, recover=float(arg))

    optimize.make_method = make
    try:
        yield
    finally:
        optimize.make_method = original


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="*", default=["adam", "warmup:10", "warmup:20", "backtrack:1", "backtrack:1.1",
                                                     "backtrack:1.25"])
    ap.add_argument("--problem", choices=["bench", "realistic"], default="bench")
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--lr", type=float, default=0.3)
    args = ap.parse_args(argv)
    pr = Problem(ProblemSpec(**BENCH)) if args.problem == "bench" else None
    for v in args.variants:
        kind, _, arg = v.partition(":")
        if kind not in ("adam", "warmup", "backtrack"):
            ap.error(f"unknown variant {v!r}")
        with _adam_replaced_by(kind, float(arg or 0)):
            if pr is not None:
                r = optimize.tune(pr, "adam", args.iterations, progress=False, warmup=True, patience=15,
                                  method_kwargs={"lr": args.lr})
                losses = [h["loss"] for h in r["history"][1:9]]
                print(f"{v}: best val {r['best_val']:.4g} at iteration {r['best_iteration']} of {r['iterations']} "
                      f"({r['stopped']}), {r['wall_s']:.1f} s; training losses {['%.3g' % x for x in losses]}",
                      flush=True)
            else:
                from twsbr_jax.cli.main import main as twsbr

                with tempfile.TemporaryDirectory() as d:
                    cmd = (f"tune --objective cvar --hardware realistic --uncertainty 0.2 --samples 64 --val-samples 128 "
                           f"--iterations {args.iterations} --method adam --lr {args.lr} --patience 30 --seed 0 "
                           f"--no-plots --no-progress --out {d}/run")
                    print(f"{v}:", flush=True)
                    if twsbr(cmd.split()) != 0:
                        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
