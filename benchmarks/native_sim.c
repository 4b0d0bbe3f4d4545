/* The benchmark's work (benchmarks/workload.py) as hand-vectorized C: the native speed limit
 * that the JAX rollout is compared with (docs/performance.md, "The native baseline").
 *
 * The same closed loop as twsbr_jax/sim/scan.py on the bench's configuration, nothing left out:
 * figure-eight reference with the lean feed-forward of the controller's nominal model, the
 * underactuated paper controller with sat switching, motor friction, torque saturation (the
 * controller's and the plant's), the sinusoidal generalized disturbance at the RK4 stage times,
 * RK4, the wheel-contact check at the start of every step (liftoff and slip statuses), the freeze
 * on a fall, a non-finite state or a contact failure, and all sixteen streaming metrics of
 * `Metrics`. The expressions follow the JAX code operation by operation, in the same order, so
 * that float64 agrees to rounding (checked by tests/test_native.py; the float32 agreement is
 * stated there and in docs/performance.md).
 *
 * Layout: structure of arrays inside a chunk of robots, robots innermost (`#pragma omp simd`
 * over the chunk, one whole control step per robot per iteration), and threads over chunks
 * (OpenMP, when the compiler has it); each chunk runs all its steps while its state stays in
 * the core's caches. sin and cos of the loop are the branch-free `sincos_r` below, so that the
 * loop vectorizes (the C library's sin is a call with branches).
 *
 * Time-only quantities (the reference rows with their derivatives, the integrated reference
 * path, the disturbance at the stage times) are computed once per call into tables, inside the
 * timed call, as the JAX rollout computes them once per step for a whole batch.
 *
 * Compiled twice by benchmarks/native_sim.py (which says why each flag): -DTWSBR_F32 gives the
 * float32 variant, else float64. No -ffast-math: reassociated sums would break the float64 check.
 */

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#ifdef TWSBR_F32
typedef float real;
#define RMAX FLT_MAX
#define SIN_ sinf
#define COS_ cosf
#define ATAN2_ atan2f
#define SQRT_ sqrtf
#define ABS_ fabsf
#else
typedef double real;
#define RMAX DBL_MAX
#define SIN_ sin
#define COS_ cos
#define ATAN2_ atan2
#define SQRT_ sqrt
#define ABS_ fabs
#endif
#define R(x) ((real)(x))

#define PI 3.141592653589793
#define MAXCHUNK 1024
#define N_PARAMS 13
#define N_METRICS 16

/* status codes (twsbr_jax/sim/status.py) */
#define OK 0
#define FELL 1
#define NONFINITE 2
#define LIFTOFF 4
#define SLIP 5

/* ------------------------------------------------------------------ branch-free sin, cos */
/* sin and cos of x together: x = q pi/2 + r with q = round(x 2/pi) (by the 1.5 2^p trick,
 * valid while |x| < 2^(p-2)), r by a three-part Cody-Waite reduction, then minimax polynomials
 * on [-pi/4, pi/4] and the quadrant's swap and signs as selects. float64: the fdlibm kernels
 * (below 1 ulp on the interval); float32: the Cephes sinf/cosf polynomials. Non-finite x gives
 * NaN for both, as sin does. Far outside the range the reduction loses accuracy; in this loop
 * the arguments are a tilt (a robot past 1 rad has fallen) and a heading (the figure eight's
 * spans [-5 pi/4, pi/4]). */
#ifdef TWSBR_F32
#define ROUND_MAGIC 12582912.0f /* 1.5 * 2^23 */
#define P1 1.5703125f
#define P2 4.837512969970703125e-4f
#define P3 7.549789954891886e-8f
static inline real sin_kernel(real r, real z) {
    return ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f) * z * r + r;
}
static inline real cos_kernel(real z) {
    return ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f) * z * z - 0.5f * z + 1.0f;
}
#else
#define ROUND_MAGIC 6755399441055744.0 /* 1.5 * 2^52 */
#define P1 1.57079632673412561417e+00
#define P2 6.07710050630396597660e-11
#define P3 2.02226624871116645580e-21
static inline real sin_kernel(real r, real z) {
    const real S1 = -1.66666666666666324348e-01, S2 = 8.33333333332248946124e-03, S3 = -1.98412698298579493134e-04,
               S4 = 2.75573137070700676789e-06, S5 = -2.50507602534068634195e-08, S6 = 1.58969099521155010221e-10;
    real v = z * r;
    real p = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)));
    return r + v * (S1 + z * p);
}
static inline real cos_kernel(real z) {
    const real C1 = 4.16666666666666019037e-02, C2 = -1.38888888888741095749e-03, C3 = 2.48015872894767294178e-05,
               C4 = -2.75573143513906633035e-07, C5 = 2.08757232129817482790e-09, C6 = -1.13596475577881948265e-11;
    real w = z * z;
    real p = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
    real hz = 0.5 * z;
    real one_hz = 1.0 - hz;
    return one_hz + (((1.0 - one_hz) - hz) + z * p);
}
#endif

static inline void sincos_r(real x, real *s_out, real *c_out) {
    const real two_over_pi = R(0.636619772367581343076);
    real q = (x * two_over_pi + ROUND_MAGIC) - ROUND_MAGIC;
    real r = ((x - q * P1) - q * P2) - q * P3;
    real z = r * r;
    real s = sin_kernel(r, z), c = cos_kernel(z);
    /* the quadrant q mod 4, in reals (selects of one width vectorize; q is a whole number) */
    real q4 = q * R(0.25);
    real fl = (q4 + ROUND_MAGIC) - ROUND_MAGIC;
    fl = fl > q4 ? fl - R(1) : fl; /* floor(q / 4) */
    real nq = q - R(4) * fl;
    *s_out = nq == R(0) ? s : (nq == R(1) ? c : (nq == R(2) ? -s : -c));
    *c_out = nq == R(0) ? c : (nq == R(1) ? -s : (nq == R(2) ? -c : s));
}

static inline real clip(real x, real lo, real hi) { return x < lo ? lo : (x > hi ? hi : x); }
/* jnp.maximum / jnp.minimum: NaN if either argument is NaN */
static inline real maxn(real a, real b) {
    real m = b > a ? b : a; /* a if b is NaN */
    return b == b ? m : b;
}
static inline real minn(real a, real b) {
    real m = b < a ? b : a;
    return b == b ? m : b;
}

/* ------------------------------------------------------------------ the reference table */
/* Taylor jets (coefficients f^(k)(t) / k!, at most 4) for the figure eight's flat outputs and
 * the lean feed-forward's derivatives: the numba baseline's reference_table, ported. */
#define JN 4
static void jmul(const real *a, const real *b, real *c, int n) {
    for (int k = 0; k < n; k++) {
        real s = 0;
        for (int i = 0; i <= k; i++) s += a[i] * b[k - i];
        c[k] = s;
    }
}
static void jdiv(const real *a, const real *b, real *q, int n) {
    for (int k = 0; k < n; k++) {
        real s = a[k];
        for (int i = 1; i <= k; i++) s -= b[i] * q[k - i];
        q[k] = s / b[0];
    }
}
static void jsqrt(const real *a, real *s, int n) {
    s[0] = SQRT_(a[0]);
    for (int k = 1; k < n; k++) {
        real acc = a[k];
        for (int i = 1; i < k; i++) acc -= s[i] * s[k - i];
        s[k] = acc / (R(2.0) * s[0]);
    }
}
static void jsincos(const real *u, real *s, real *c, int n) {
    s[0] = SIN_(u[0]);
    c[0] = COS_(u[0]);
    for (int k = 1; k < n; k++) {
        real ss = 0, cc = 0;
        for (int j = 1; j <= k; j++) {
            ss += (real)j * u[j] * c[k - j];
            cc -= (real)j * u[j] * s[k - j];
        }
        s[k] = ss / (real)k;
        c[k] = cc / (real)k;
    }
}
static void jatan2(const real *y, const real *x, real *h, int n) {
    /* d atan2(y, x) = (x y' - y x') / (x^2 + y^2) */
    real dy[JN], dx[JN], a[JN], b[JN], num[JN], xx[JN], yy[JN], den[JN], g[JN];
    for (int k = 0; k < n - 1; k++) {
        dy[k] = (real)(k + 1) * y[k + 1];
        dx[k] = (real)(k + 1) * x[k + 1];
    }
    jmul(x, dy, a, n - 1);
    jmul(y, dx, b, n - 1);
    for (int k = 0; k < n - 1; k++) num[k] = a[k] - b[k];
    jmul(x, x, xx, n - 1);
    jmul(y, y, yy, n - 1);
    for (int k = 0; k < n - 1; k++) den[k] = xx[k] + yy[k];
    jdiv(num, den, g, n - 1);
    h[0] = ATAN2_(y[0], x[0]);
    for (int k = 1; k < n; k++) h[k] = g[k - 1] / (real)k;
}

static void fig8_flat_jets(real amp, real period, real t, real *theta, real *v) {
    real w = R(2 * PI) / period;
    real xd[JN], yd[JN], nyd[JN], a[JN], b[JN], s2[JN];
    real fact = 1, wk = 1, w2k = 1;
    for (int k = 0; k < JN; k++) {
        if (k > 0) {
            fact *= (real)k;
            wk *= w;
            w2k *= R(2) * w;
        }
        /* the k-th derivative of cos(w t) is w^k cos(w t + k pi / 2) */
        xd[k] = amp * w * wk * COS_(w * t + (real)k * R(PI / 2)) / fact;
        yd[k] = amp * w * w2k * COS_(R(2) * w * t + (real)k * R(PI / 2)) / fact;
        nyd[k] = -yd[k];
    }
    jatan2(xd, nyd, theta, JN);
    theta[0] += R(-PI / 2);
    jmul(xd, xd, a, JN);
    jmul(yd, yd, b, JN);
    for (int k = 0; k < JN; k++) s2[k] = a[k] + b[k];
    jsqrt(s2, v, JN);
}

static void fig8_flat(real amp, real period, real t, real *theta, real *v) {
    real w = R(2 * PI) / period;
    real xd = amp * w * COS_(w * t), yd = amp * w * COS_(R(2) * w * t);
    *theta = R(-PI / 2) + ATAN2_(xd, -yd);
    *v = SQRT_(xd * xd + yd * yd);
}

/* references.lean_angle on jets (n = 3): Newton's method from the small-angle solution */
static void lean_jet(const real *nom, const real *acc, const real *om, int iterations, real *a) {
    const int n = 3;
    real M = nom[0], l = nom[4], g = nom[10], r = nom[2], rho = nom[13];
    real m22 = M + R(2) * nom[1] + R(2) * nom[8] / (r * r);
    real J = nom[5] - nom[7] + M * (l * l);
    real w2[JN], den[JN], num[JN], sa[JN], ca[JN], t1[JN], t2[JN], t3[JN], t4[JN], f[JN], df[JN], cc[JN], s2[JN],
        d[JN], ccs[JN];
    jmul(om, om, w2, n);
    for (int k = 0; k < n; k++) {
        den[k] = (k == 0 ? M * g * l : R(0)) + rho * r * M * l * w2[k] + J * w2[k];
        num[k] = (rho * r * m22 + M * l) * acc[k];
    }
    jdiv(num, den, a, n);
    for (int it = 0; it < iterations; it++) {
        jsincos(a, sa, ca, n);
        for (int k = 0; k < n; k++) t1[k] = (k == 0 ? rho * r * m22 : R(0)) + M * l * ca[k];
        jmul(t1, acc, t2, n);  /* (rho r m22 + M l ca) acc */
        jmul(sa, w2, t3, n);   /* sa w2 */
        jmul(w2, ca, t4, n);   /* w2 ca */
        for (int k = 0; k < n; k++) t1[k] = (k == 0 ? M * g * l : R(0)) + J * t4[k];
        jmul(sa, t1, d, n);    /* sa (M g l + J w2 ca) */
        for (int k = 0; k < n; k++) f[k] = t2[k] - rho * r * M * l * t3[k] - d[k];
        jmul(sa, acc, t2, n);  /* sa acc */
        jmul(ca, w2, t3, n);   /* ca w2 */
        jmul(ca, ca, cc, n);
        jmul(sa, sa, s2, n);
        for (int k = 0; k < n; k++) d[k] = cc[k] - s2[k];
        jmul(w2, d, ccs, n);   /* w2 (ca^2 - sa^2) */
        for (int k = 0; k < n; k++) df[k] = -M * l * t2[k] - rho * r * M * l * t3[k] - M * g * l * ca[k] - J * ccs[k];
        jdiv(f, df, t1, n);
        for (int k = 0; k < n; k++) a[k] = a[k] - t1[k];
    }
}

/* columns of the reference table: row k holds the reference at t_k = k dt */
enum { R_TH, R_OM, R_OMD, R_V, R_VD, R_AL, R_ALD, R_ALDD, R_THN, R_S, R_X, R_Y, R_IS, R_IX, R_IY, N_REF };

static void reference_row(real amp, real period, const real *nom, double dt, int k, real *row) {
    real t = (real)k * R(dt);
    real th[JN], v[JN], acc[3], om[3], al[3];
    fig8_flat_jets(amp, period, t, th, v);
    for (int j = 0; j < 3; j++) {
        acc[j] = (real)(j + 1) * v[j + 1];
        om[j] = (real)(j + 1) * th[j + 1];
    }
    lean_jet(nom, acc, om, 3, al);
    row[R_TH] = th[0];
    row[R_OM] = th[1];
    row[R_OMD] = R(2) * th[2];
    row[R_V] = v[0];
    row[R_VD] = v[1];
    row[R_AL] = al[0];
    row[R_ALD] = al[1];
    row[R_ALDD] = R(2) * al[2];
    real thn, vn;
    fig8_flat(amp, period, t + R(dt), &thn, &vn); /* the heading at t_k + dt, for the heading metric */
    row[R_THN] = thn;
    /* increments of (s_d, X_d, Y_d) over [t_k, t_k + dt] by Simpson's rule */
    real th0, v0, th1, v1, th2, v2;
    fig8_flat(amp, period, t, &th0, &v0);
    fig8_flat(amp, period, t + R(dt / 2), &th1, &v1);
    fig8_flat(amp, period, t + R(dt), &th2, &v2);
    real h6 = R(dt / 6);
    row[R_IS] = h6 * (v0 + R(4) * v1 + v2);
    row[R_IX] = h6 * (v0 * COS_(th0) + R(4) * (v1 * COS_(th1)) + v2 * COS_(th2));
    row[R_IY] = h6 * (v0 * SIN_(th0) + R(4) * (v1 * SIN_(th1)) + v2 * SIN_(th2));
}

/* D1 at time t: dist = [a1, a2, a3, frequency, phase, push torque, push time, push duration] */
static void disturbance_at(const real *dist, real t, real *d) {
    real s = SIN_(R(2 * PI) * dist[3] * t + dist[4]);
    real push = (t >= dist[6] && t < dist[6] + dist[7]) ? dist[5] : R(0);
    d[0] = dist[0] * s;
    d[1] = dist[1] * s;
    d[2] = dist[2] * s + push;
}

/* ------------------------------------------------------------------ one chunk's arrays */
typedef struct {
    /* state */
    real X[MAXCHUNK], Y[MAXCHUNK], th[MAXCHUNK], s[MAXCHUNK], al[MAXCHUNK], om[MAXCHUNK], v[MAXCHUNK], ad[MAXCHUNK];
    /* controller state (integrals of r_theta and sigma), previous command, status (as a real) */
    real i0[MAXCHUNK], i1[MAXCHUNK], up0[MAXCHUNK], up1[MAXCHUNK], st[MAXCHUNK];
    /* plant constants (dynamics.plant_constants) */
    real lim[MAXCHUNK], r[MAXCHUNK], b[MAXCHUNK], b_r[MAXCHUNK], neg_cf[MAXCHUNK], ml[MAXCHUNK], neg_ml[MAXCHUNK],
        j[MAXCHUNK], mgl[MAXCHUNK], m11_0[MAXCHUNK], m11_s[MAXCHUNK], m11_c[MAXCHUNK], m22[MAXCHUNK], m33[MAXCHUNK];
    /* contact constants (contact.contact_constants) */
    real kw[MAXCHUNK], kmass[MAXCHUNK], kml2[MAXCHUNK], kinv_b[MAXCHUNK], kizz_ixx[MAXCHUNK], kixx[MAXCHUNK],
        kizz[MAXCHUNK], kiyy[MAXCHUNK], kgyro[MAXCHUNK], kyaw_w[MAXCHUNK];
    /* metrics, in Metrics order */
    real m[N_METRICS][MAXCHUNK];
} Chunk;

typedef struct {
    /* the controller's nominal model, as the JAX expressions group it */
    real m11_0, m11_s, izz, m22, m33, ml, neg_ml, J, mgl, neg_cf, b, b_r, r, two_b, lim;
    /* gains */
    real lam0, lam1, lam2, c, kp0, kp1, ki0, ki1, kr0, kr1, phi;
} Nominal;

static void load_chunk(Chunk *restrict c, const real *params, int i0, int n, const real *x0) {
    for (int i = 0; i < n; i++) {
        const real *p = params + (size_t)(i0 + i) * N_PARAMS;
        real M = p[0], m = p[1], r = p[2], tr = p[3], l = p[4], ixx = p[5], iyy = p[6], izz = p[7], iw = p[8],
             iwd = p[9], g = p[10], cf = p[11], lim = p[12];
        real b = tr / R(2);
        c->lim[i] = lim;
        c->r[i] = r;
        c->b[i] = b;
        c->b_r[i] = b / r;
        c->neg_cf[i] = -cf;
        c->ml[i] = M * l;
        c->neg_ml[i] = -(M * l);
        c->j[i] = ixx - izz + M * (l * l);
        c->mgl[i] = M * g * l;
        c->m11_0[i] = R(2) * (b * b) * (m + iw / (r * r)) + R(2) * iwd;
        c->m11_s[i] = ixx + M * (l * l);
        c->m11_c[i] = izz;
        c->m22[i] = M + R(2) * m + R(2) * iw / (r * r);
        c->m33[i] = iyy + M * (l * l);
        c->kw[i] = (M + R(2) * m) * g;
        c->kmass[i] = M + R(2) * m;
        c->kml2[i] = M * (l * l);
        c->kinv_b[i] = R(1) / b;
        c->kizz_ixx[i] = izz - ixx;
        c->kixx[i] = ixx;
        c->kizz[i] = izz;
        c->kiyy[i] = iyy;
        c->kgyro[i] = R(2) * iw / r;
        c->kyaw_w[i] = R(2) * (m * (b * b) + iwd);
        c->X[i] = x0[0];
        c->Y[i] = x0[1];
        c->th[i] = x0[2];
        c->s[i] = x0[3];
        c->al[i] = x0[4];
        c->om[i] = x0[5];
        c->v[i] = x0[6];
        c->ad[i] = x0[7];
        c->i0[i] = c->i1[i] = c->up0[i] = c->up1[i] = c->st[i] = 0;
        for (int q = 0; q < N_METRICS; q++) c->m[q][i] = 0;
        c->m[13][i] = RMAX; /* min_normal_force starts at the largest number */
    }
}

/* accelerations (dynamics.accel_fast) at sin/cos sa, ca of the tilt */
#define ACCEL(sa, ca, om_, v_, ad_, d, aw, av, aa)                                                   \
    do {                                                                                              \
        real fr_ = neg_cf * ((v_ + b * om_) / r - ad_);                                               \
        real fl_ = neg_cf * ((v_ - b * om_) / r - ad_);                                               \
        real f1_ = b_r * (fr_ - fl_), f2_ = (fr_ + fl_) / r, f3_ = -(fr_ + fl_);                      \
        real h1_ = om_ * sa * (ml * v_ + R(2) * ad_ * j * ca);                                        \
        real h2_ = neg_ml * sa * (ad_ * ad_ + om_ * om_);                                             \
        real h3_ = -sa * (mgl + om_ * om_ * j * ca);                                                  \
        real q1_ = uf0 + f1_ + (d)[0] - h1_, q2_ = uf1 + f2_ + (d)[1] - h2_, q3_ = uf2 + f3_ + (d)[2] - h3_; \
        real m11_ = m11_0 + m11_s * (sa * sa) + m11_c * (ca * ca);                                   \
        real m23_ = ml * ca;                                                                          \
        real det_ = m22 * m33 - m23_ * m23_;                                                          \
        aw = q1_ / m11_;                                                                              \
        av = (m33 * q2_ - m23_ * q3_) / det_;                                                         \
        aa = (m22 * q3_ - m23_ * q2_) / det_;                                                         \
    } while (0)

static void run_chunk(Chunk *restrict c, int n, const Nominal *nm, const real *restrict ref, const real *restrict dtab,
                      double dt, int steps, double fall_angle, double settle_time, double mu) {
    const real h = R(dt / 2), dtr = R(dt), w6 = R(dt / 6), tc = R(dt);
    const real fall = R(fall_angle), half_fall = R(0.5 * fall_angle), mu_sq = R(mu * mu);
    /* The first step counted after settle, (k + 1) dt > settle_time, in integers (as the JAX rollout). */
    const int first_settled = (int)ceil(settle_time / dt - 1e-9);
    const Nominal N = *nm;
    for (int k = 0; k < steps; k++) {
        const real *rk = ref + (size_t)k * N_REF, *rn = ref + (size_t)(k + 1) * N_REF;
        const real rth = rk[R_TH], rom = rk[R_OM], romd = rk[R_OMD], rv = rk[R_V], rvd = rk[R_VD], ral = rk[R_AL],
                   rald = rk[R_ALD], raldd = rk[R_ALDD], rs = rk[R_S];
        const real thn = rk[R_THN], xdn = rn[R_X], ydn = rn[R_Y];
        const real *dk = dtab + (size_t)k * 9; /* D1 at t, t + dt/2, t + dt */
        const real d1[3] = {dk[0], dk[1], dk[2]}, d2[3] = {dk[3], dk[4], dk[5]}, d4[3] = {dk[6], dk[7], dk[8]};
        const real t = (real)k * tc;
        const real settled = k >= first_settled ? R(1) : R(0);
        const real kpos = k > 0 ? R(1) : R(0);
#pragma omp simd
        for (int i = 0; i < n; i++) {
            const real X = c->X[i], Y = c->Y[i], th = c->th[i], s = c->s[i], al = c->al[i], om = c->om[i], v = c->v[i],
                       ad = c->ad[i];
            const real i0 = c->i0[i], i1 = c->i1[i], up0 = c->up0[i], up1 = c->up1[i], st = c->st[i];
            const real lim = c->lim[i], r = c->r[i], b = c->b[i], b_r = c->b_r[i], neg_cf = c->neg_cf[i], ml = c->ml[i],
                       neg_ml = c->neg_ml[i], j = c->j[i], mgl = c->mgl[i], m11_0 = c->m11_0[i], m11_s = c->m11_s[i],
                       m11_c = c->m11_c[i], m22 = c->m22[i], m33 = c->m33[i];

            /* ---- controller (control/paper.py, underactuated, sat switching) */
            real sa1, ca1;
            sincos_r(al, &sa1, &ca1);
            const real e0 = rth - th, e1 = rs - s, e2 = ral - al;
            const real ed0 = rom - om, ed1 = rv - v, ed2 = rald - ad;
            const real r_0 = ed0 + N.lam0 * e0, r_1 = ed1 + N.lam1 * e1, r_2 = ed2 + N.lam2 * e2;
            const real zd0 = rom + N.lam0 * e0, zd1 = rv + N.lam1 * e1, zd2 = rald + N.lam2 * e2;
            const real zdd0 = romd + N.lam0 * ed0, zdd1 = rvd + N.lam1 * ed1, zdd2 = raldd + N.lam2 * ed2;
            const real nm11 = N.m11_0 + N.m11_s * (sa1 * sa1) + N.izz * (ca1 * ca1);
            const real nm23 = N.ml * ca1;
            const real c1 = N.J * sa1 * ca1 * ad * zd0 + N.ml * sa1 * om * zd1 + N.J * sa1 * ca1 * om * zd2;
            const real frn = N.neg_cf * ((v + N.b * om) / N.r - ad), fln = N.neg_cf * ((v - N.b * om) / N.r - ad);
            const real fn1 = N.b_r * (frn - fln), fn2 = (frn + fln) / N.r, fn3 = -(frn + fln);
            const real tau_yaw = nm11 * zdd0 + c1 + (-fn1) + (N.kp0 * r_0 + N.ki0 * i0 + N.kr0 * clip(r_0 / N.phi, -1, 1));
            const real ndet = N.m22 * N.m33 - nm23 * nm23;
            const real nh2 = N.neg_ml * sa1 * (ad * ad + om * om);
            const real nh3 = -sa1 * (N.mgl + om * om * N.J * ca1);
            const real q2 = fn2 - nh2, q3 = fn3 - nh3;
            const real b_s = (N.m33 + N.r * nm23) / ndet, f_s = (N.m33 * q2 - nm23 * q3) / ndet;
            const real b_a = ((-N.r) * N.m22 - nm23) / ndet, f_a = (N.m22 * q3 - nm23 * q2) / ndet;
            const real beta = b_a + N.c * b_s;
            const real sigma = r_2 + N.c * r_1;
            const real f_m = (zdd2 + N.c * zdd1 - f_a - N.c * f_s) / beta;
            const real sgn = beta > 0 ? R(1) : (beta < 0 ? R(-1) : R(0));
            const real force = f_m + sgn * (N.kp1 * sigma + N.ki1 * i1 + N.kr1 * clip(sigma / N.phi, -1, 1));
            real u0 = clip(N.r * force / R(2) + N.r * tau_yaw / N.two_b, -N.lim, N.lim);
            real u1 = clip(N.r * force / R(2) - N.r * tau_yaw / N.two_b, -N.lim, N.lim);

            /* ---- plant: B1 sat(u) held over the step, RK4 with D1 at the stage times */
            const real ts0 = clip(u0, -lim, lim), ts1 = clip(u1, -lim, lim);
            const real uf0 = b_r * (ts0 - ts1), uf1 = (ts0 + ts1) / r, uf2 = -(ts0 + ts1);
            real a1w, a1v, a1a, a2w, a2v, a2a, a3w, a3v, a3a, a4w, a4v, a4a;
            ACCEL(sa1, ca1, om, v, ad, d1, a1w, a1v, a1a);
            real st1, ct1;
            sincos_r(th, &st1, &ct1);
            const real th2 = th + h * om, al2 = al + h * ad, om2 = om + h * a1w, v2 = v + h * a1v, ad2 = ad + h * a1a;
            real sa2, ca2, st2, ct2;
            sincos_r(al2, &sa2, &ca2);
            sincos_r(th2, &st2, &ct2);
            ACCEL(sa2, ca2, om2, v2, ad2, d2, a2w, a2v, a2a);
            const real th3 = th + h * om2, al3 = al + h * ad2, om3 = om + h * a2w, v3 = v + h * a2v, ad3 = ad + h * a2a;
            real sa3, ca3, st3, ct3;
            sincos_r(al3, &sa3, &ca3);
            sincos_r(th3, &st3, &ct3);
            ACCEL(sa3, ca3, om3, v3, ad3, d2, a3w, a3v, a3a);
            const real th4 = th + dtr * om3, al4 = al + dtr * ad3, om4 = om + dtr * a3w, v4 = v + dtr * a3v,
                       ad4 = ad + dtr * a3a;
            real sa4, ca4, st4, ct4;
            sincos_r(al4, &sa4, &ca4);
            sincos_r(th4, &st4, &ct4);
            ACCEL(sa4, ca4, om4, v4, ad4, d4, a4w, a4v, a4a);
            const real nX = X + w6 * (v * ct1 + R(2) * (v2 * ct2) + R(2) * (v3 * ct3) + v4 * ct4);
            const real nY = Y + w6 * (v * st1 + R(2) * (v2 * st2) + R(2) * (v3 * st3) + v4 * st4);
            const real nth = th + w6 * (om + R(2) * om2 + R(2) * om3 + om4);
            const real ns = s + w6 * (v + R(2) * v2 + R(2) * v3 + v4);
            const real nal = al + w6 * (ad + R(2) * ad2 + R(2) * ad3 + ad4);
            const real nom = om + w6 * (a1w + R(2) * a2w + R(2) * a3w + a4w);
            const real nv = v + w6 * (a1v + R(2) * a2v + R(2) * a3v + a4v);
            const real nad = ad + w6 * (a1a + R(2) * a2a + R(2) * a3a + a4a);

            /* ---- wheel contact at the step's start (contact.contact_margins), first-stage accelerations */
            const real vw = v * om;
            const real qq = R(2) * ca1 * ad * om + sa1 * a1w;
            const real mlal = ml * vw + c->kml2[i] * qq;
            const real lat = c->kmass[i] * vw + ml * qq;
            const real w_ad = om * ad;
            const real roll = -ca1 * mlal + c->kizz_ixx[i] * (sa1 * ca1 * a1w + (ca1 * ca1 - sa1 * sa1) * w_ad) -
                              c->kiyy[i] * w_ad - c->kgyro[i] * vw - r * lat;
            const real yaw = sa1 * mlal + (c->kixx[i] * sa1 * sa1 + c->kizz[i] * ca1 * ca1 + c->kyaw_w[i]) * a1w -
                             R(2) * c->kizz_ixx[i] * sa1 * ca1 * w_ad - d1[0];
            const real n_sum = c->kw[i] - ml * (sa1 * a1a + ca1 * (ad * ad));
            const real f_sum = c->kmass[i] * a1v + ml * (ca1 * a1a - sa1 * (ad * ad + om * om)) - d1[1];
            const real dn = roll * c->kinv_b[i], df = yaw * c->kinv_b[i];
            const real n_r = R(0.5) * (n_sum - dn), n_l = R(0.5) * (n_sum + dn);
            const real f_r = R(0.5) * (f_sum + df), f_l = R(0.5) * (f_sum - df);
            const real n_min = minn(n_r, n_l);
            const real nr_ = n_min > 0 ? n_r : R(1), nl_ = n_min > 0 ? n_l : R(1), ns_ = n_min > 0 ? n_sum : R(1);
            const real fr2 = (f_r / nr_) * (f_r / nr_), fl2 = (f_l / nl_) * (f_l / nl_), la2 = (lat / ns_) * (lat / ns_);
            const real ratio_sq = n_min > 0 ? maxn(fr2, fl2) + la2 : R(0);

            /* ---- status; freeze on a fall, a non-finite state or a contact failure. The
             * conditions are 0/1 reals: selects of one width are what the vectorizer takes. */
            real fin = ABS_(nX) <= RMAX ? R(1) : R(0);
            fin = ABS_(nY) <= RMAX ? fin : R(0);
            fin = ABS_(nth) <= RMAX ? fin : R(0);
            fin = ABS_(ns) <= RMAX ? fin : R(0);
            fin = ABS_(nal) <= RMAX ? fin : R(0);
            fin = ABS_(nom) <= RMAX ? fin : R(0);
            fin = ABS_(nv) <= RMAX ? fin : R(0);
            fin = ABS_(nad) <= RMAX ? fin : R(0);
            const real fell = ABS_(nal) > fall ? fin : R(0);
            const real liftoff = n_min < 0 ? R(1) : R(0);
            const real slip = n_min < 0 ? R(0) : (ratio_sq > mu_sq ? R(1) : R(0));
            const real alive = st == R(OK) ? R(1) : R(0);
            const real st_new = alive != 0 ? (liftoff != 0 ? R(LIFTOFF)
                                              : slip != 0 ? R(SLIP)
                                              : fin != 0  ? (fell != 0 ? R(FELL) : R(OK))
                                                          : R(NONFINITE))
                                           : st;
            const real accept = alive * fin * (R(1) - liftoff) * (R(1) - slip);
            const real Xa = accept != 0 ? nX : X, Ya = accept != 0 ? nY : Y, tha = accept != 0 ? nth : th,
                       sa_ = accept != 0 ? ns : s, ala = accept != 0 ? nal : al, oma = accept != 0 ? nom : om,
                       va = accept != 0 ? nv : v, ada = accept != 0 ? nad : ad;
            c->X[i] = Xa;
            c->Y[i] = Ya;
            c->th[i] = tha;
            c->s[i] = sa_;
            c->al[i] = ala;
            c->om[i] = oma;
            c->v[i] = va;
            c->ad[i] = ada;
            c->i0[i] = accept != 0 ? i0 + tc * r_0 : i0;
            c->i1[i] = accept != 0 ? i1 + tc * sigma : i1;
            u0 = accept != 0 ? u0 : up0;
            u1 = accept != 0 ? u1 : up1;
            c->st[i] = st_new;

            /* ---- streaming metrics at t_{k+1} (scan.py's Metrics) */
            const real ex = Xa - xdn, ey = Ya - ydn;
            const real pos_sq = ex * ex + ey * ey;
            const real pe = pos_sq > 0 ? SQRT_(pos_sq > 0 ? pos_sq : R(1)) : R(0);
            c->m[0][i] = maxn(c->m[0][i], pe);
            c->m[1][i] = settled != 0 ? maxn(c->m[1][i], pe) : c->m[1][i];
            c->m[2][i] = c->m[2][i] + pos_sq;
            c->m[3][i] = c->m[3][i] + (settled != 0 ? pos_sq : R(0));
            c->m[4][i] = maxn(c->m[4][i], ABS_(ala));
            c->m[5][i] = maxn(c->m[5][i], maxn(ABS_(u0), ABS_(u1)));
            c->m[6][i] = c->m[6][i] + (thn - tha) * (thn - tha);
            c->m[7][i] = c->m[7][i] + (ral - al) * (ral - al);
            c->m[8][i] = c->m[8][i] + (u0 * u0 + u1 * u1);
            const real x0e = maxn(ABS_(u0) - lim, R(0)), x1e = maxn(ABS_(u1) - lim, R(0));
            c->m[9][i] = c->m[9][i] + (x0e * x0e + x1e * x1e);
            c->m[10][i] = c->m[10][i] + (ABS_(u0 - up0) + ABS_(u1 - up1)) * kpos;
            const real te = maxn(ABS_(ala) - half_fall, R(0));
            c->m[11][i] = c->m[11][i] + te * te;
            c->m[12][i] = c->m[12][i] + (st_new == R(OK) ? R(1) : R(0));
            /* not from a step whose accelerations went non-finite (the metric itself is never NaN) */
            c->m[13][i] = alive != 0 ? (n_min < c->m[13][i] ? n_min : c->m[13][i]) : c->m[13][i];
            c->m[14][i] = alive != 0 ? (ratio_sq > c->m[14][i] ? ratio_sq : c->m[14][i]) : c->m[14][i];
            /* status liftoff or slip, as one comparison (a chain of boolean selects defeats the vectorizer) */
            c->m[15][i] = c->m[15][i] + ((st_new - R(LIFTOFF)) * (st_new - R(SLIP)) == 0 ? R(0.25) : R(0));
            c->up0[i] = u0;
            c->up1[i] = u1;
        }
    }
}

/* sincos_r over an array, for the tests of its accuracy */
void twsbr_sincos(const real *x, int n, real *s, real *c) {
    for (int i = 0; i < n; i++) sincos_r(x[i], s + i, c + i);
}

/* sizeof(real) of this build, and the OpenMP threads it may use (0: built without OpenMP) */
int twsbr_real_size(void) { return (int)sizeof(real); }
int twsbr_openmp_threads(void) {
#ifdef _OPENMP
    return omp_get_max_threads();
#else
    return 0;
#endif
}

/* Simulate nb robots for `steps` control steps of dt.
 * params (nb, 13) Params fields in numba_sim.PARAM_FIELDS order; nom (14,) the nominal fields
 * plus rho (1: body reaction; the only case built here); gains (14,) [lam0..2, c, kp0..2,
 * ki0..2, kr0..2, phi]; x0 (8,); dist (8,) as disturbance_at. Outputs: state (nb, 8), status
 * (nb,), metrics (nb, 16) in Metrics order. Returns 0, or -1 for a chunk outside [1, 1024],
 * -2 when out of memory, -3 for a nominal model without body reaction. */
int twsbr_simulate(const real *params, int nb, const real *nom, const real *gains, const real *x0, real amp, real period,
                   const real *dist, double dt, int steps, double fall_angle, double settle_time, double mu, int threads,
                   int chunk, real *out_state, int32_t *out_status, real *out_metrics) {
    if (chunk < 1 || chunk > MAXCHUNK) return -1;
    if (nom[13] != R(1)) return -3;
    if (threads < 1) threads = 1;
    real *ref = malloc(sizeof(real) * (size_t)(steps + 1) * N_REF);
    real *dtab = malloc(sizeof(real) * (size_t)steps * 9);
    if (!ref || !dtab) {
        free(ref);
        free(dtab);
        return -2;
    }
    int failed = 0;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int k = 0; k <= steps; k++) {
        reference_row(amp, period, nom, dt, k, ref + (size_t)k * N_REF);
        if (k < steps) {
            real t = (real)k * R(dt);
            disturbance_at(dist, t, dtab + (size_t)k * 9);
            disturbance_at(dist, t + R(dt / 2), dtab + (size_t)k * 9 + 3);
            disturbance_at(dist, t + R(dt), dtab + (size_t)k * 9 + 6);
        }
    }
    /* the integrated reference path, summed step by step as the rollout's carry does */
    {
        real s_d = 0, x_d = 0, y_d = 0;
        for (int k = 0; k <= steps; k++) {
            real *row = ref + (size_t)k * N_REF;
            row[R_S] = s_d;
            row[R_X] = x_d;
            row[R_Y] = y_d;
            s_d = s_d + row[R_IS];
            x_d = x_d + row[R_IX];
            y_d = y_d + row[R_IY];
        }
    }
    Nominal nm;
    {
        real M = nom[0], m = nom[1], r = nom[2], tr = nom[3], l = nom[4], ixx = nom[5], iyy = nom[6], izz = nom[7],
             iw = nom[8], iwd = nom[9], g = nom[10], cf = nom[11], lim = nom[12];
        real b = tr / R(2);
        nm.m11_0 = R(2) * (b * b) * (m + iw / (r * r)) + R(2) * iwd;
        nm.m11_s = ixx + M * (l * l);
        nm.izz = izz;
        nm.m22 = M + R(2) * m + R(2) * iw / (r * r);
        nm.m33 = iyy + M * (l * l);
        nm.ml = M * l;
        nm.neg_ml = -M * l;
        nm.J = ixx - izz + M * (l * l);
        nm.mgl = M * g * l;
        nm.neg_cf = -cf;
        nm.b = b;
        nm.b_r = b / r;
        nm.r = r;
        nm.two_b = R(2) * b;
        nm.lim = lim;
        nm.lam0 = gains[0];
        nm.lam1 = gains[1];
        nm.lam2 = gains[2];
        nm.c = gains[3];
        nm.kp0 = gains[4];
        nm.kp1 = gains[5];
        nm.ki0 = gains[7];
        nm.ki1 = gains[8];
        nm.kr0 = gains[10];
        nm.kr1 = gains[11];
        nm.phi = gains[13];
    }
    const int nchunks = (nb + chunk - 1) / chunk;
#pragma omp parallel num_threads(threads)
    {
        Chunk *c = aligned_alloc(64, sizeof(Chunk));
        if (!c) {
#pragma omp atomic write
            failed = 1;
        }
#pragma omp for schedule(dynamic, 1)
        for (int q = 0; q < nchunks; q++) {
            if (!c) continue;
            const int i0 = q * chunk, n = nb - i0 < chunk ? nb - i0 : chunk;
            load_chunk(c, params, i0, n, x0);
            run_chunk(c, n, &nm, ref, dtab, dt, steps, fall_angle, settle_time, mu);
            for (int i = 0; i < n; i++) {
                real *so = out_state + (size_t)(i0 + i) * 8;
                so[0] = c->X[i];
                so[1] = c->Y[i];
                so[2] = c->th[i];
                so[3] = c->s[i];
                so[4] = c->al[i];
                so[5] = c->om[i];
                so[6] = c->v[i];
                so[7] = c->ad[i];
                out_status[i0 + i] = (int32_t)c->st[i];
                for (int qq = 0; qq < N_METRICS; qq++) out_metrics[(size_t)(i0 + i) * N_METRICS + qq] = c->m[qq][i];
            }
        }
        free(c);
    }
    free(ref);
    free(dtab);
    return failed ? -2 : 0;
}
