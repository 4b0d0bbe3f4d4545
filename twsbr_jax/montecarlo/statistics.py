"""Statistics of a sweep's samples (NumPy only): quantiles, CVaR, success rates, worst samples,
rank sensitivities, and JSON-safe values (a metric that does not exist is null, never 0)."""

from __future__ import annotations

import math

import numpy as np

from twsbr_jax.model.params import Params, field_names
from twsbr_jax.sim.status import FAILURES, INVALID, OK, STATUS_NAMES

def metric_names(samples: dict) -> list[str]:
    """Float metric columns of a samples dict (metrics.json names), in summarize() order."""
    keys = [
        "max_position_error_m", "max_position_error_after_settle_m", "rms_position_error_m",
        "rms_position_error_after_settle_m", "max_abs_tilt_rad", "final_heading_error_rad",
        "final_distance_error_m", "final_tilt_rad", "max_abs_torque_Nm", "min_normal_force_N", "max_friction_ratio",
        "max_abs_voltage_V", "max_abs_current_A",  # with DC motors only (model.hardware)
        "max_abs_voltage_demand_V", "max_abs_current_demand_A",
    ]
    return [k for k in keys if k in samples]


def cvar(x, level: float = 0.95) -> float:
    """Conditional value at risk: the mean of the worst (largest) ceil((1 - level) n) values."""
    x = np.asarray(x, float)
    k = max(1, int(math.ceil((1 - level) * x.size - 1e-9)))
    return float(np.mean(np.partition(x, x.size - k)[x.size - k:]))


def _stats(x) -> dict:
    x = np.asarray(x, float)
    q = np.quantile(x, [0.5, 0.95, 0.99])
    return {
        "mean": float(np.mean(x)),
        "std": float(np.std(x)),
        "p50": float(q[0]),
        "p95": float(q[1]),
        "p99": float(q[2]),
        "max": float(np.max(x)),
        "cvar95": cvar(x, 0.95),
    }


def _finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def summarize_samples(
    samples: dict,
    *,
    uncertain: tuple = (),
    metric: str = "max_position_error_m",
    sensitivity_metric: str = "rms_position_error_m",
    worst: int = 5,
    nominal: Params | None = None,
    centres: dict | None = None,
) -> dict:
    """Study summary from per-sample arrays (a SweepResult's `samples`, or samples.npz).

    Statistics are over ok samples only (status 0): falls, non-finite runs, wheel liftoffs and
    slips, and invalid parameters are counted and excluded, so no statistic is NaN; the summary says how many were
    excluded. With no ok sample the statistics are None.

    Args:
        uncertain: the sampled quantities to rank (Params fields and randomized outputs).
        metric: the headline metric (top-level quantiles, cvar95, worst samples).
        sensitivity_metric: a second metric for the rank correlations (the smooth one the
            gradients use).
        worst: how many worst samples to list.
        nominal: the plant at the centre, to report worst samples' relative deviations and to
            rank against |p - nominal|.
        centres: centres of the other sampled quantities (`uncertainty.centres`), same use.

    Returns:
        A JSON-ready dict; see the keys below (docs/architecture.md lists the required ones).
    """
    status = np.asarray(samples["status"])
    n = int(status.size)
    ok = status == OK
    n_ok = int(ok.sum())
    counts = {name: int((status == c).sum()) for c, name in STATUS_NAMES.items()}
    excluded = n - n_ok
    names = metric_names(samples)
    # A metric that does not exist for the study (NaN in every sample: "after settle" in runs
    # shorter than the settle time) has no statistics: None, listed in "metrics_not_available".
    missing = [m for m in names if np.isnan(np.asarray(samples[m], float)).all()]
    per_metric = {m: (_stats(np.asarray(samples[m])[ok]) if n_ok and m not in missing else None) for m in names}
    head = per_metric.get(metric)
    out = {
        "samples": n,
        "ok": n_ok,
        "success_rate": n_ok / n,
        "fell": counts["fell"],
        "nonfinite": counts["nonfinite"],
        "invalid": counts["invalid"],
        "liftoff": counts["liftoff"],
        "slip": counts["slip"],
        "excluded": {
            "count": excluded,
            "by_status": {k: v for k, v in counts.items() if k != "ok"},
            "note": (
                f"statistics are over the {n_ok} ok samples; {excluded} excluded "
                f"({counts['fell']} fell, {counts['nonfinite']} non-finite, {counts['liftoff']} wheel liftoff, "
                f"{counts['slip']} wheel slip, {counts['invalid']} invalid parameters)"
            ),
        },
        "metric": metric,
        "quantiles": None if head is None else {k: head[k] for k in ("p50", "p95", "p99", "max")},
        "cvar95": None if head is None else head["cvar95"],
        "metrics": per_metric,
        "metrics_not_available": missing,
    }
    if "inertia_redraws" in samples:
        # The sampler's rule for physically possible robots (uncertainty._possible_inertias).
        from twsbr_jax.montecarlo.uncertainty import MAX_REDRAWS

        rd = np.asarray(samples["inertia_redraws"])
        out["physically_possible"] = {
            "redrawn": int((rd > 0).sum()),
            "projected": int((rd >= MAX_REDRAWS).sum()),
            "note": (f"{int((rd > 0).sum())} of {n} samples drew inertias no rigid body has (wheel Iw > 2 Iwd, or a "
                     "body inertia above the sum of the other two) and were redrawn until possible; 'projected' "
                     f"counts those still impossible after {MAX_REDRAWS} draws, moved onto the bound"),
        }

    # Worst samples: failures first (fell, non-finite, liftoff, slip; by id), then ok ones by the metric.
    failed = np.flatnonzero(np.isin(status, FAILURES))
    order = list(failed[:worst])
    if len(order) < worst and n_ok:
        ok_idx = np.flatnonzero(ok)
        vals = np.asarray(samples[metric])[ok_idx]
        order += list(ok_idx[np.argsort(-vals, kind="stable")][: worst - len(order)])
    entries = []
    for i in order:
        e = {
            "sample_id": int(samples["sample_id"][i]),
            "status": STATUS_NAMES[int(status[i])],
            metric: _finite_or_none(samples[metric][i]),
            sensitivity_metric: _finite_or_none(samples[sensitivity_metric][i]) if sensitivity_metric in samples else None,
            "params": {f: _jsonable_value(samples[f][i]) for f in uncertain if f in samples},
        }
        if nominal is not None:
            e["relative_deviation"] = {
                f: _finite_or_none(samples[f][i] / getattr(nominal, f) - 1)
                for f in uncertain
                if f in field_names() and float(getattr(nominal, f)) not in (0.0, math.inf)
            }
        entries.append(e)
    out["worst_samples"] = entries

    # Rank correlations of each uncertain quantity with the metrics, over ok samples.
    from scipy.stats import spearmanr

    sens = {}
    for f in uncertain:
        if f not in samples or np.asarray(samples[f]).ndim != 1:
            continue
        x = np.asarray(samples[f], float)[ok]
        row = {}
        for m in dict.fromkeys((metric, sensitivity_metric)):
            y = np.asarray(samples[m], float)[ok] if m in samples else None
            if y is None or n_ok < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
                row[f"spearman_{m}"] = None
            else:
                row[f"spearman_{m}"] = _finite_or_none(spearmanr(x, y).statistic)
        # The controller keeps the nominal model, so errors often grow with the mismatch in
        # either direction (a U shape that a plain rank correlation misses): rank against
        # |p - nominal| too.
        if centres is not None and f in centres:
            centre = centres[f]
        elif nominal is not None and f in field_names():
            centre = float(getattr(nominal, f))
        else:
            centre = None
        for m in dict.fromkeys((metric, sensitivity_metric)):
            key = f"spearman_absdev_{m}"
            if centre is None or m not in samples or n_ok < 3:
                row[key] = None
                continue
            dev = np.abs(x - centre)
            y = np.asarray(samples[m], float)[ok]
            row[key] = _finite_or_none(spearmanr(dev, y).statistic) if np.ptp(dev) > 0 and np.ptp(y) > 0 else None
        # Success against the parameter over every simulated sample (a point-biserial rank view).
        sim = status != INVALID
        xs, ys = np.asarray(samples[f], float)[sim], ok[sim].astype(float)
        row["spearman_success"] = (
            _finite_or_none(spearmanr(xs, ys).statistic) if xs.size >= 3 and np.ptp(xs) > 0 and np.ptp(ys) > 0 else None
        )
        sens[f] = row
    out["sensitivity"] = sens
    out["sensitivity_ranking"] = rank_sensitivity(sens, metric)
    return out


def rank_sensitivity(sens: dict, metric: str) -> list[str]:
    """Uncertain quantities by decreasing rank correlation with the metric: the larger of
    |rho(p, metric)| and |rho(|p - nominal|, metric)| (None counts as 0)."""

    def score(f):
        return max(abs(sens[f].get(f"spearman_{metric}") or 0.0), abs(sens[f].get(f"spearman_absdev_{metric}") or 0.0))

    return sorted(sens, key=lambda f: -score(f))


def gradient_summary(g, samples: dict) -> dict:
    """Per field: mean gradient, and the first-order change of the metric for a one-std change
    of the parameter (mean |grad| x std over the sweep), which is comparable across fields."""
    out = {}
    for j, f in enumerate(g.fields):
        col = g.grads[:, j]
        fin = np.isfinite(col)
        std = float(np.std(np.asarray(samples[f], float)[np.asarray(samples["status"]) == OK])) if f in samples else 0.0
        out[f] = {
            "gradient_mean": _finite_or_none(np.mean(col[fin])) if fin.any() else None,
            "gradient_abs_mean": _finite_or_none(np.mean(np.abs(col[fin]))) if fin.any() else None,
            "effect_per_std": _finite_or_none(np.mean(np.abs(col[fin])) * std) if fin.any() else None,
            "samples": int(fin.sum()),
        }
    ranking = sorted(out, key=lambda f: -(out[f]["effect_per_std"] or 0.0))
    finite_rows = int(np.isfinite(g.grads).all(axis=1).sum()) if g.grads.size else 0
    return {
        "metric": g.metric, "samples": int(len(g.ids)), "finite_samples": finite_rows,
        "note": "non-finite gradients are excluded from the means", "per_field": out, "ranking": ranking,
    }


def _jsonable_value(v):
    a = np.asarray(v)
    return float(a) if a.ndim == 0 else a.tolist()
