"""The controller seam: what the rollout asks of any control law.

A controller is two things:
- a static, hashable object (a frozen dataclass) that implements the protocol below; it is part
  of the compiled program, like the integrator's name;
- a params pytree: every number the law uses (gains, its own model of the robot), the thing that
  `vmap` batches, the Monte Carlo keeps fixed and the tuner differentiates.

Once per control period the rollout calls

    out = controller.step(params, measurement, reference, state, period)

with `measurement` the measured `State` (noise and sensors applied), `reference` the
`RefSample` at that instant, `state` the controller's own state (integrators, filters, delay
lines: any pytree, from `controller.init(params, dtype)`), and `period` the control period [s] (a
Python float). It returns `ControlOut(command, state, info)`: `command` is the three-tuple
(tau_R, tau_L, 0) of wheel torques [N m] for `mode = "underactuated"` or the generalized force
[N m, N, N m] on [theta, s, alpha] for `mode = "fully-actuated"`; `info` is a tuple of scalars
recorded beside the trajectory (the paper's law gives its sliding variables; `()` for none).

Everything must be pure JAX (no Python branching on values) so that the closed loop stays one
`lax.scan` under jit, vmap, grad and shard_map. A step that goes non-finite freezes the robot and
its controller state (the rollout's status codes), so a law need not guard against NaN itself.

docs/examples/custom_controller.py writes a cascaded PID against this protocol and runs it in
`simulate`, the Monte Carlo and the tuner.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable


class ControlOut(NamedTuple):
    command: tuple  # (tau_R, tau_L, 0) underactuated; generalized force (3,) fully actuated
    state: Any  # the controller's new state
    info: tuple = ()  # scalars recorded beside the trajectory (e.g. sliding variables)


@runtime_checkable
class Controller(Protocol):
    """A control law the rollout can run (see the module docstring)."""

    mode: str  # "underactuated" (two wheel torques) or "fully-actuated" (generalized force)

    def init(self, params: Any, dtype) -> Any:
        """The controller state at t = 0 (a pytree of `dtype` scalars; `()` for none)."""
        ...

    def step(self, params: Any, measurement, reference, state: Any, period: float) -> ControlOut:
        """One control period: command, new state and diagnostics."""
        ...


def check_controller(controller) -> None:
    """Raise a one-line ValueError when `controller` does not implement the protocol."""
    missing = [n for n in ("mode", "init", "step") if not hasattr(controller, n)]
    if missing:
        raise ValueError(f"controller {controller!r} lacks {missing}: see twsbr_jax.control.protocol")
    if controller.mode not in ("underactuated", "fully-actuated"):
        raise ValueError(f"controller mode {controller.mode!r} must be 'underactuated' or 'fully-actuated'")
    try:
        hash(controller)
    except TypeError:
        raise ValueError(f"controller {controller!r} must be hashable (a frozen dataclass): it is part of "
                         "the compiled program") from None
