"""Issue 16's open question: one gain set robust on the realistic robot and within the paper's
2 mm on the nominal ideal robot?

Adam on the sum of two log objectives, from the shipped `tuned` set:

    J(z) = log CVaR_0.9 of the loss over 64 realistic robots at +-20 % (12 corners; the shipped
           `tuned` problem)  +  weight * log loss of the nominal ideal robot (the `tuned-nominal`
           problem, in float32 here)

both through the same gain map around the same start gains, the gradient the sum of the two
reverse-mode gradients. After each iteration the 128 held-out realistic robots and the nominal
ideal robot are evaluated; the point kept is the one with the smallest nominal ideal error among
those that keep every held-out robot up. That point is then validated like the shipped sets
(`benchmarks.shipped_gains.study`: 1 024 fresh robots, seed 7, both profiles).

    python -m benchmarks.two_robot_tuning [--iterations 30] [--lr 0.05] [--weight 1] [--out benchmarks/results]

writes two_robot_tuning.json (history and validation) and two_robot_tuning_gains.json there.
About 10 minutes on 2 quiet cores.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.two_robot_tuning", description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--weight", type=float, default=1.0, help="weight of the nominal ideal robot's log loss")
    p.add_argument("--samples", type=int, default=1024, help="fresh robots of the final validation")
    p.add_argument("--out", default=str(Path(__file__).parent / "results"))
    a = p.parse_args(argv)
    if a.iterations < 1 or not a.lr > 0 or not a.weight >= 0 or a.samples < 1:
        p.error(f"--iterations {a.iterations} and --samples {a.samples} must be >= 1, --lr {a.lr} > 0, "
                f"--weight {a.weight} >= 0")

    from twsbr_jax.host import configure

    configure()
    import jax.numpy as jnp
    import optax

    from tuning.loss import cvar_exact
    from tuning.problem import Problem, ProblemSpec
    from twsbr_jax.benchmarks.shipped_gains import study
    from twsbr_jax.cli.options import SHIPPED_GAINS
    from twsbr_jax.control.gains import load_gains
    from twsbr_jax.io import write_json_atomic
    from twsbr_jax.model import hardware as hwm

    g0 = load_gains(SHIPPED_GAINS["tuned"])
    robust = Problem(ProblemSpec(objective="cvar", samples=64, val_samples=128, corners=12, dtype="float32"),
                     gains=g0, hardware=hwm.profile("realistic", "paper"))
    ideal = Problem(ProblemSpec(objective="nominal", dtype="float32"), gains=g0)
    assert robust.gmap.names == ideal.gmap.names

    def evaluate(z):
        ev_r, ev_i = robust.evaluate(z), ideal.evaluate(z)
        return {"held_out_success": float(np.mean(ev_r.status == 0)),
                # val_value's exact CVaR, from the same rollout of the held-out robots
                "held_out_cvar": float(cvar_exact(jnp.asarray(ev_r.losses), robust.spec.cvar_level)),
                "ideal_nominal_error_m": float(ev_i.max_error_after_settle[0]) if ev_i.status[0] == 0 else None}

    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(a.lr))
    z = np.zeros(robust.gmap.size, np.float32)
    state = opt.init(jnp.asarray(z))
    history = [{"iteration": 0, **evaluate(z)}]
    best = (z, history[0])
    t0 = time.perf_counter()
    for it in range(1, a.iterations + 1):
        vr, gr = robust.loss_value_and_grad(jnp.asarray(z))
        vi, gi = ideal.loss_value_and_grad(jnp.asarray(z))
        g = np.asarray(gr) + a.weight * np.asarray(gi)
        if not np.all(np.isfinite(g)):  # never a NaN into the gains: skip the step
            history.append({"iteration": it, "skipped": "non-finite gradient"})
            continue
        upd, state = opt.update(jnp.asarray(g), state)
        z = np.asarray(optax.apply_updates(jnp.asarray(z), upd))
        rec = {"iteration": it, "objective": float(vr) + a.weight * float(vi), **evaluate(z),
               "wall_s": time.perf_counter() - t0}
        history.append(rec)
        err = rec["ideal_nominal_error_m"]
        print(f"{it}: held-out up {rec['held_out_success']:.1%}, nominal ideal robot "
              + ("fell" if err is None else f"{1e3 * err:.2f} mm"), flush=True)
        best_err = best[1]["ideal_nominal_error_m"]
        if rec["held_out_success"] == 1.0 and err is not None and (best_err is None or err < best_err):
            best = (z, rec)

    gains = robust.gmap.gains(best[0])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    gains_path = out / "two_robot_tuning_gains.json"
    args = sys.argv[1:] if argv is None else list(argv)
    meta = {"command": " ".join(["python -m benchmarks.two_robot_tuning", *args]), "start": "tuned",
            "best_iteration": best[1]["iteration"], "weight": a.weight, "lr": a.lr}
    write_json_atomic(gains_path, {**gains.to_dict(), "meta": meta})
    with tempfile.TemporaryDirectory() as work:
        rows = [study(str(gains_path), profile, a.samples, Path(work)) for profile in ("realistic", "ideal")]
    write_json_atomic(out / "two_robot_tuning.json", {"doc": __doc__, "meta": meta, "history": history,
                                                      "validation": rows})
    for r in rows:
        print(f"{r['profile']}: success {r['success_rate']:.1%}, p95 {r['p95_m']}, over the limits "
              f"{r['samples_asking_over_the_limits']}, nominal robot {r['nominal_status']} "
              f"{r['nominal_max_error_after_settle_m']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
