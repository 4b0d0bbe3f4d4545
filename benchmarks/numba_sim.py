"""The native-code baseline: the same closed loop as `twsbr_jax.sim.scan`, in numba, parallel
over robots with `prange`.

Same work as the JAX rollout of the benchmark (figure-eight reference, underactuated paper
controller with sat switching and lean feed-forward from the controller's nominal model, motor
friction, torque saturation, sinusoidal disturbance, RK4, freeze on a fall, the thirteen
streaming metrics): nothing is simplified, and nothing extra is done.

Quantities that depend on time only (the reference with its derivatives, the lean
feed-forward, the integrated reference position, the disturbance at the RK4 stage times) are
computed once per step for the whole batch, exactly as the vmapped JAX rollout does (there they
are unbatched, so XLA evaluates them once per step). They are computed inside the timed call, in
numba: `reference_table` evaluates the figure eight and the lean feed-forward with truncated
Taylor arithmetic (the derivatives JAX takes with nested `jax.jvp`).

`simulate(...)` runs robots in parallel; `simulate.py_func`-style pure-Python execution of the
same source is the plain-Python baseline (`simulate_python`).
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
    from numba import njit, prange

    HAVE_NUMBA = True
except ImportError:  # the plain-Python baseline still works
    HAVE_NUMBA = False
    prange = range

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


# Layout of the per-robot plant parameter rows (Params field order).
PARAM_FIELDS = (
    "body_mass",
    "wheel_mass",
    "wheel_radius",
    "track",
    "com_height",
    "body_inertia_roll",
    "body_inertia_pitch",
    "body_inertia_yaw",
    "wheel_inertia_axle",
    "wheel_inertia_diameter",
    "gravity",
    "motor_friction",
    "torque_limit",
)
N_METRICS = 13
# Columns of the reference table (one row per control step, steps + 1 rows).
(R_TH, R_OM, R_OMD, R_S, R_V, R_VD, R_AL, R_ALD, R_ALDD, R_X, R_Y) = range(11)
N_REF = 11


# ------------------------------------------------------------------ truncated Taylor series
# A jet is an array of Taylor coefficients c_k = f^(k)(t) / k!, truncated at a fixed order.
@njit(cache=True)
def _jmul(a, b):
    n = a.shape[0]
    c = np.zeros(n)
    for k in range(n):
        s = 0.0
        for i in range(k + 1):
            s += a[i] * b[k - i]
        c[k] = s
    return c


@njit(cache=True)
def _jdiv(a, b):
    n = a.shape[0]
    q = np.zeros(n)
    for k in range(n):
        s = a[k]
        for i in range(1, k + 1):
            s -= b[i] * q[k - i]
        q[k] = s / b[0]
    return q


@njit(cache=True)
def _jsqrt(a):
    n = a.shape[0]
    s = np.zeros(n)
    s[0] = math.sqrt(a[0])
    for k in range(1, n):
        acc = a[k]
        for i in range(1, k):
            acc -= s[i] * s[k - i]
        s[k] = acc / (2.0 * s[0])
    return s


@njit(cache=True)
def _jsincos(u):
    n = u.shape[0]
    s = np.zeros(n)
    c = np.zeros(n)
    s[0] = math.sin(u[0])
    c[0] = math.cos(u[0])
    for k in range(1, n):
        ss = 0.0
        cc = 0.0
        for j in range(1, k + 1):
            ss += j * u[j] * c[k - j]
            cc -= j * u[j] * s[k - j]
        s[k] = ss / k
        c[k] = cc / k
    return s, c


@njit(cache=True)
def _jderiv(a):
    """Jet of f' (one order shorter)."""
    n = a.shape[0]
    d = np.zeros(n - 1)
    for k in range(n - 1):
        d[k] = (k + 1) * a[k + 1]
    return d


@njit(cache=True)
def _jatan2(y, x):
    """atan2(y, x) as a jet: its derivative is (x y' - y x') / (x^2 + y^2)."""
    n = y.shape[0]
    xs, ys = x[: n - 1].copy(), y[: n - 1].copy()
    num = _jmul(xs, _jderiv(y)) - _jmul(ys, _jderiv(x))
    g = _jdiv(num, _jmul(xs, xs) + _jmul(ys, ys))
    h = np.zeros(n)
    h[0] = math.atan2(y[0], x[0])
    for k in range(1, n):
        h[k] = g[k - 1] / k
    return h


@njit(cache=True)
def _const(v, n):
    a = np.zeros(n)
    a[0] = v
    return a


@njit(cache=True)
def _fig8_flat_jets(amp, period, t, n):
    """Jets (order n - 1) of the flat outputs theta_d, v_d of the figure eight at t."""
    w = 2 * math.pi / period
    xd = np.zeros(n)
    yd = np.zeros(n)
    fact = 1.0
    for k in range(n):
        if k > 0:
            fact *= k
        # k-th derivative of cos(w t) is w^k cos(w t + k pi / 2)
        xd[k] = amp * w * w**k * math.cos(w * t + k * math.pi / 2) / fact
        yd[k] = amp * w * (2 * w) ** k * math.cos(2 * w * t + k * math.pi / 2) / fact
    theta = _jatan2(xd, -yd)
    theta[0] += -math.pi / 2
    v = _jsqrt(_jmul(xd, xd) + _jmul(yd, yd))
    return theta, v


@njit(cache=True)
def _fig8_flat(amp, period, t):
    w = 2 * math.pi / period
    xd = amp * w * math.cos(w * t)
    yd = amp * w * math.cos(2 * w * t)
    return -math.pi / 2 + math.atan2(xd, -yd), math.sqrt(xd**2 + yd**2)


@njit(cache=True)
def _lean_jet(nom, accel, omega, iterations):
    """`references.lean_angle` on jets: Newton's method from the small-angle solution."""
    M, l, g, r = nom[0], nom[4], nom[10], nom[2]
    rho = nom[13]
    m22 = M + 2 * nom[1] + 2 * nom[8] / r**2
    J = nom[5] - nom[7] + M * l**2
    n = accel.shape[0]
    w2 = _jmul(omega, omega)
    den = _const(M * g * l, n) + rho * r * M * l * w2 + J * w2
    a = _jdiv((rho * r * m22 + M * l) * accel, den)
    for _ in range(iterations):
        sa, ca = _jsincos(a)
        f = (
            _jmul(_const(rho * r * m22, n) + M * l * ca, accel)
            - rho * r * M * l * _jmul(sa, w2)
            - _jmul(sa, _const(M * g * l, n) + J * _jmul(w2, ca))
        )
        df = (
            -M * l * _jmul(sa, accel)
            - rho * r * M * l * _jmul(ca, w2)
            - M * g * l * ca
            - J * _jmul(w2, _jmul(ca, ca) - _jmul(sa, sa))
        )
        a = a - _jdiv(f, df)
    return a


@njit(cache=True)
def reference_table(amp, period, nom, dt, steps):
    """(steps + 1, N_REF) reference rows at t_k = k dt (RefSample order plus X_d, Y_d), the
    integrated s_d, X_d, Y_d by Simpson's rule as in the rollout."""
    tab = np.zeros((steps + 1, N_REF))
    s_d, x_d, y_d = 0.0, 0.0, 0.0
    for k in range(steps + 1):
        t = k * dt
        th, v = _fig8_flat_jets(amp, period, t, 4)
        acc = np.array([v[1], 2 * v[2], 3 * v[3]])
        om = np.array([th[1], 2 * th[2], 3 * th[3]])
        al = _lean_jet(nom, acc, om, 3)
        tab[k, R_TH] = th[0]
        tab[k, R_OM] = th[1]
        tab[k, R_OMD] = 2 * th[2]
        tab[k, R_V] = v[0]
        tab[k, R_VD] = v[1]
        tab[k, R_AL] = al[0]
        tab[k, R_ALD] = al[1]
        tab[k, R_ALDD] = 2 * al[2]
        tab[k, R_S] = s_d
        tab[k, R_X] = x_d
        tab[k, R_Y] = y_d
        # Simpson's rule over [t, t + dt] for (s_d, X_d, Y_d)
        th0, v0 = _fig8_flat(amp, period, t)
        th1, v1 = _fig8_flat(amp, period, t + dt / 2)
        th2, v2 = _fig8_flat(amp, period, t + dt)
        s_d = s_d + dt / 6 * (v0 + 4 * v1 + v2)
        x_d = x_d + dt / 6 * (v0 * math.cos(th0) + 4 * (v1 * math.cos(th1)) + v2 * math.cos(th2))
        y_d = y_d + dt / 6 * (v0 * math.sin(th0) + 4 * (v1 * math.sin(th1)) + v2 * math.sin(th2))
    return tab


@njit(cache=True)
def disturbance_table(dist, dt, steps):
    """(steps, 3 stage times t, t + dt/2, t + dt, 3) generalized disturbance D1.

    dist = [a1, a2, a3, frequency, phase, push_torque, push_time, push_duration].
    """
    tab = np.zeros((steps, 3, 3))
    for k in range(steps):
        t0 = k * dt
        for j in range(3):
            t = t0 + 0.5 * dt * j
            s = math.sin(2 * math.pi * dist[3] * t + dist[4])
            push = dist[5] if (t >= dist[6] and t < dist[6] + dist[7]) else 0.0
            tab[k, j, 0] = dist[0] * s
            tab[k, j, 1] = dist[1] * s
            tab[k, j, 2] = dist[2] * s + push
    return tab


# ---------------------------------------------------------------------------- the plant
@njit(cache=True, inline="always")
def _accel(pc, alpha, omega, v, alpha_dot, uf0, uf1, uf2, d0, d1, d2):
    """Closed-form accelerations (dynamics.accel_fast); pc holds the plant constants."""
    r, b, b_r, neg_cf, ml, neg_ml, j, mgl, m11_0, m11_s, m11_c, m22, m33, rho = (
        pc[1], pc[2], pc[3], pc[4], pc[5], pc[6], pc[7], pc[8], pc[9], pc[10], pc[11], pc[12], pc[13], pc[14]
    )
    sa = math.sin(alpha)
    ca = math.cos(alpha)
    fr = neg_cf * ((v + b * omega) / r - alpha_dot)
    fl = neg_cf * ((v - b * omega) / r - alpha_dot)
    f1 = b_r * (fr - fl)
    f2 = (fr + fl) / r
    f3 = -(fr + fl) * rho
    h1 = omega * sa * (ml * v + 2 * alpha_dot * j * ca)
    h2 = neg_ml * sa * (alpha_dot**2 + omega**2)
    h3 = -sa * (mgl + omega**2 * j * ca)
    q1 = uf0 + f1 + d0 - h1
    q2 = uf1 + f2 + d1 - h2
    q3 = uf2 + f3 + d2 - h3
    m11 = m11_0 + m11_s * sa**2 + m11_c * ca**2
    m23 = ml * ca
    det = m22 * m33 - m23**2
    return q1 / m11, (m33 * q2 - m23 * q3) / det, (m22 * q3 - m23 * q2) / det


@njit(cache=True)
def plant_constants(params, body_reaction=True):
    """(B, 15) rows [lim, r, b, b/r, -cf, M l, -M l, J, M g l, m11_0, m11_s, m11_c, m22, m33, rho]."""
    n = params.shape[0]
    out = np.zeros((n, 15))
    for i in range(n):
        M, m, r, tr, l, ixx, iyy, izz, iw, iwd, g, cf, lim = params[i]
        b = tr / 2
        out[i, 0] = lim
        out[i, 1] = r
        out[i, 2] = b
        out[i, 3] = b / r
        out[i, 4] = -cf
        out[i, 5] = M * l
        out[i, 6] = -M * l
        out[i, 7] = ixx - izz + M * l**2
        out[i, 8] = M * g * l
        out[i, 9] = 2 * b**2 * (m + iw / r**2) + 2 * iwd
        out[i, 10] = ixx + M * l**2
        out[i, 11] = izz
        out[i, 12] = M + 2 * m + 2 * iw / r**2
        out[i, 13] = iyy + M * l**2
        out[i, 14] = 1.0 if body_reaction else 0.0
    return out


def _clip(x, lo, hi):
    return min(max(x, lo), hi)


_clip = njit(cache=True, inline="always")(_clip)


# ---------------------------------------------------------------------------- the loop
def _simulate(plants, nom, gains, x0, reft, distt, dt, steps, fall_angle, settle_time, out_state, out_status, out_metrics):
    """plants (B, 15) plant constants; nom (14,) nominal Params fields + rho; gains (14,)
    [lam0, lam1, lam2, c, kp0, kp1, kp2, ki0, ki1, ki2, kr0, kr1, kr2, phi]; x0 (8,)."""
    nb = plants.shape[0]
    # nominal model constants (the controller's own model)
    M0, m0, r0, tr0, l0 = nom[0], nom[1], nom[2], nom[3], nom[4]
    ixx0, iyy0, izz0, iw0, iwd0, g0, cf0, lim0, rho0 = nom[5], nom[6], nom[7], nom[8], nom[9], nom[10], nom[11], nom[12], nom[13]
    b0 = tr0 / 2
    lam0, lam1, lam2, cc = gains[0], gains[1], gains[2], gains[3]
    kp0, kp1, ki0, ki1, kr0, kr1, phi = gains[4], gains[5], gains[7], gains[8], gains[10], gains[11], gains[13]
    half = 0.5 * fall_angle
    first_settled = math.ceil(settle_time / dt - 1e-9)
    for i in prange(nb):
        pc = plants[i]
        lim = pc[0]
        X, Y, th, s, al, om, v, ad = x0[0], x0[1], x0[2], x0[3], x0[4], x0[5], x0[6], x0[7]
        i0, i1 = 0.0, 0.0
        up0, up1 = 0.0, 0.0
        status = 0
        mpe = mpes = sspe = sspes = mat = mau = ssh = sst = sse = ssx = tv = ste = alive_steps = 0.0
        for k in range(steps):
            ref = reft[k]
            # ---- controller (controller.paper_control, underactuated, sat switching)
            e0, e1, e2 = ref[R_TH] - th, ref[R_S] - s, ref[R_AL] - al
            ed0, ed1, ed2 = ref[R_OM] - om, ref[R_V] - v, ref[R_ALD] - ad
            r_0 = ed0 + lam0 * e0
            r_1 = ed1 + lam1 * e1
            r_2 = ed2 + lam2 * e2
            zd0 = ref[R_OM] + lam0 * e0
            zd1 = ref[R_V] + lam1 * e1
            zd2 = ref[R_ALD] + lam2 * e2
            zdd0 = ref[R_OMD] + lam0 * ed0
            zdd1 = ref[R_VD] + lam1 * ed1
            zdd2 = ref[R_ALDD] + lam2 * ed2
            sn, cs = math.sin(al), math.cos(al)
            m11 = 2 * b0**2 * (m0 + iw0 / r0**2) + 2 * iwd0 + (ixx0 + M0 * l0**2) * sn**2 + izz0 * cs**2
            m22 = M0 + 2 * m0 + 2 * iw0 / r0**2
            m23 = M0 * l0 * cs
            m33 = iyy0 + M0 * l0**2
            J = ixx0 - izz0 + M0 * l0**2
            c1 = J * sn * cs * ad * zd0 + M0 * l0 * sn * om * zd1 + J * sn * cs * om * zd2
            frn = -cf0 * ((v + b0 * om) / r0 - ad)
            fln = -cf0 * ((v - b0 * om) / r0 - ad)
            fn1 = b0 / r0 * (frn - fln)
            fn2 = (frn + fln) / r0
            fn3 = -(frn + fln) * rho0
            tau_yaw = m11 * zdd0 + c1 + (-fn1) + (kp0 * r_0 + ki0 * i0 + kr0 * _clip(r_0 / phi, -1.0, 1.0))
            det = m22 * m33 - m23**2
            h2 = -M0 * l0 * sn * (ad**2 + om**2)
            h3 = -sn * (M0 * g0 * l0 + om**2 * J * cs)
            q2 = fn2 - h2
            q3 = fn3 - h3
            b_s = (m33 + rho0 * r0 * m23) / det
            f_s = (m33 * q2 - m23 * q3) / det
            b_a = (-rho0 * r0 * m22 - m23) / det
            f_a = (m22 * q3 - m23 * q2) / det
            beta = b_a + cc * b_s
            sigma = r_2 + cc * r_1
            f_m = (zdd2 + cc * zdd1 - f_a - cc * f_s) / beta
            sgn = 1.0 if beta > 0 else (-1.0 if beta < 0 else 0.0)
            force = f_m + sgn * (kp1 * sigma + ki1 * i1 + kr1 * _clip(sigma / phi, -1.0, 1.0))
            u0 = _clip(r0 * force / 2 + r0 * tau_yaw / (2 * b0), -lim0, lim0)
            u1 = _clip(r0 * force / 2 - r0 * tau_yaw / (2 * b0), -lim0, lim0)
            # ---- plant: B1 sat(u) held over the step, RK4 with the disturbance at stage times
            ts0, ts1 = _clip(u0, -lim, lim), _clip(u1, -lim, lim)
            uf0 = pc[3] * (ts0 - ts1)
            uf1 = (ts0 + ts1) / pc[1]
            uf2 = -(ts0 + ts1) * pc[14]
            dd = distt[k]
            a1w, a1v, a1a = _accel(pc, al, om, v, ad, uf0, uf1, uf2, dd[0, 0], dd[0, 1], dd[0, 2])
            h = dt / 2
            th2, al2, om2, v2, ad2 = th + h * om, al + h * ad, om + h * a1w, v + h * a1v, ad + h * a1a
            a2w, a2v, a2a = _accel(pc, al2, om2, v2, ad2, uf0, uf1, uf2, dd[1, 0], dd[1, 1], dd[1, 2])
            th3, al3, om3, v3, ad3 = th + h * om2, al + h * ad2, om + h * a2w, v + h * a2v, ad + h * a2a
            a3w, a3v, a3a = _accel(pc, al3, om3, v3, ad3, uf0, uf1, uf2, dd[1, 0], dd[1, 1], dd[1, 2])
            th4, al4, om4, v4, ad4 = th + dt * om3, al + dt * ad3, om + dt * a3w, v + dt * a3v, ad + dt * a3a
            a4w, a4v, a4a = _accel(pc, al4, om4, v4, ad4, uf0, uf1, uf2, dd[2, 0], dd[2, 1], dd[2, 2])
            w6 = dt / 6
            nX = X + w6 * (v * math.cos(th) + 2 * (v2 * math.cos(th2)) + 2 * (v3 * math.cos(th3)) + v4 * math.cos(th4))
            nY = Y + w6 * (v * math.sin(th) + 2 * (v2 * math.sin(th2)) + 2 * (v3 * math.sin(th3)) + v4 * math.sin(th4))
            nth = th + w6 * (om + 2 * om2 + 2 * om3 + om4)
            ns = s + w6 * (v + 2 * v2 + 2 * v3 + v4)
            nal = al + w6 * (ad + 2 * ad2 + 2 * ad3 + ad4)
            nom_ = om + w6 * (a1w + 2 * a2w + 2 * a3w + a4w)
            nv = v + w6 * (a1v + 2 * a2v + 2 * a3v + a4v)
            nad = ad + w6 * (a1a + 2 * a2a + 2 * a3a + a4a)
            # ---- freeze on a fall or a non-finite state
            alive = status == 0
            finite = (
                math.isfinite(nX) and math.isfinite(nY) and math.isfinite(nth) and math.isfinite(ns)
                and math.isfinite(nal) and math.isfinite(nom_) and math.isfinite(nv) and math.isfinite(nad)
            )
            tilt_prev = al
            if alive:
                if finite:
                    status = 1 if abs(nal) > fall_angle else 0
                    X, Y, th, s, al, om, v, ad = nX, nY, nth, ns, nal, nom_, nv, nad
                    i0 = i0 + dt * r_0
                    i1 = i1 + dt * sigma
                else:
                    status = 2
            else:
                u0, u1 = up0, up1
            # ---- streaming metrics at t_{k+1}
            nxt = reft[k + 1]
            pe = math.sqrt((X - nxt[R_X]) ** 2 + (Y - nxt[R_Y]) ** 2)
            mpe = max(mpe, pe)
            if k >= first_settled:  # (k + 1) dt > settle_time, in integers (as the JAX rollout)
                mpes = max(mpes, pe)
                sspes += pe**2
            sspe += pe**2
            mat = max(mat, abs(al))
            mau = max(mau, max(abs(u0), abs(u1)))
            ssh += (nxt[R_TH] - th) ** 2
            sst += (ref[R_AL] - tilt_prev) ** 2
            sse += u0**2 + u1**2
            ssx += max(abs(u0) - lim, 0.0) ** 2 + max(abs(u1) - lim, 0.0) ** 2
            if k > 0:
                tv += abs(u0 - up0) + abs(u1 - up1)
            ste += max(abs(al) - half, 0.0) ** 2
            if status == 0:
                alive_steps += 1.0
            up0, up1 = u0, u1
        out_state[i, 0] = X
        out_state[i, 1] = Y
        out_state[i, 2] = th
        out_state[i, 3] = s
        out_state[i, 4] = al
        out_state[i, 5] = om
        out_state[i, 6] = v
        out_state[i, 7] = ad
        out_status[i] = status
        mm = out_metrics[i]
        mm[0], mm[1], mm[2], mm[3], mm[4], mm[5], mm[6] = mpe, mpes, sspe, sspes, mat, mau, ssh
        mm[7], mm[8], mm[9], mm[10], mm[11], mm[12] = sst, sse, ssx, tv, ste, alive_steps


if HAVE_NUMBA:
    _simulate_nb = njit(parallel=True, fastmath=False, cache=True)(_simulate)


def _pure(fn):
    """`fn` re-bound to pure-Python versions of every jitted helper (the plain-Python baseline
    must not call compiled code)."""
    import types

    g = dict(globals())
    for name, obj in list(g.items()):
        if hasattr(obj, "py_func"):
            g[name] = obj.py_func
    g["prange"] = range
    for name, obj in list(g.items()):
        if isinstance(obj, types.FunctionType) and obj.__module__ == __name__:
            g[name] = types.FunctionType(obj.__code__, g, name, obj.__defaults__)
    fn = getattr(fn, "py_func", fn)
    return types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__)


def _run(kernel, tables, plants, nom, gains, x0, amp, period, dist, dt, steps, fall_angle, settle_time):
    reft = tables[0](amp, period, nom, dt, steps)
    distt = tables[1](dist, dt, steps)
    pcs = tables[2](plants, True)
    nb = plants.shape[0]
    st = np.zeros((nb, 8))
    status = np.zeros(nb, np.int64)
    met = np.zeros((nb, N_METRICS))
    kernel(pcs, nom, gains, x0, reft, distt, dt, steps, fall_angle, settle_time, st, status, met)
    return st, status, met


def simulate(plants, nom, gains, x0, amp, period, dist, dt, steps, fall_angle=1.0, settle_time=5.0):
    """Run robots in parallel (numba). plants (B, 13) Params fields in PARAM_FIELDS order;
    nom (14,) the nominal fields plus rho (1.0 with body reaction); gains (14,); x0 (8,);
    dist (8,). Returns (final state (B, 8), status (B,), metrics (B, 13)) in float64; the
    reference tables are computed inside, once per step."""
    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed (pip install 'twsbr-jax[bench]')")
    return _run(
        _simulate_nb, (reference_table, disturbance_table, plant_constants), plants, nom, gains, x0,
        amp, period, dist, dt, steps, fall_angle, settle_time,
    )


def simulate_python(plants, nom, gains, x0, amp, period, dist, dt, steps, fall_angle=1.0, settle_time=5.0):
    """The same source executed by the Python interpreter (the plain-Python baseline)."""
    py = (_pure(reference_table), _pure(disturbance_table), _pure(plant_constants))
    return _run(_pure(_simulate), py, plants, nom, gains, x0, amp, period, dist, dt, steps, fall_angle, settle_time)


# --------------------------------------------------------------- from the library's objects
def pack(plants, cp, reference, disturbance):
    """numpy arrays for `simulate` from a (batched) Params, ControllerParams, Figure8, Disturbance."""
    from twsbr_jax.model.params import field_names

    assert tuple(field_names()) == PARAM_FIELDS
    cols = [np.broadcast_to(np.asarray(getattr(plants, n), np.float64), np.shape(plants.body_mass)) for n in PARAM_FIELDS]
    pl = np.stack([np.atleast_1d(c) for c in cols], -1)
    p0 = cp.nominal
    nom = np.array([float(getattr(p0, n)) for n in PARAM_FIELDS] + [1.0 if p0.body_reaction else 0.0])
    g = cp.gains
    gains = np.array(
        list(np.asarray(g.lam, float)) + [float(g.c)] + list(np.asarray(g.kp, float)) + list(np.asarray(g.ki, float))
        + list(np.asarray(g.kr, float)) + [float(g.phi)]
    )
    d = disturbance
    dist = np.array(
        list(np.asarray(d.sine_amplitude, float)) + [float(d.sine_frequency), float(d.sine_phase), float(d.push_torque),
                                                   float(d.push_time), float(d.push_duration)]
    )
    return pl, nom, gains, float(reference.amplitude), float(reference.period), dist
