"""Speed figures of the offline runner, printed, never asserted (``ehb-hil bench --offline``).

The closed loop is run once per controller on the default 2 rad half-sine; then the recorded inputs
are replayed through each part alone (plant, sensors, observer, law) so the breakdown sums to about
the whole. All figures come from the same run, so their ratios are comparable on a noisy machine.
"""

from __future__ import annotations

import time

from ehb_hil.core.build import build_hall, build_push_rod, build_rig
from ehb_hil.core.offline import run_closed_loop
from ehb_hil.params import load_rig_config

__all__ = ["offline_benchmark"]


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def offline_benchmark(*, repeat: int = 3, config: dict | None = None) -> dict[str, dict[str, float]]:
    """Measure µs per control step for each controller and print a table.

    Parameters
    ----------
    repeat : int
        Runs per figure; the fastest is kept (the least disturbed by other load).
    config : dict, optional
        Full parameter set; the defaults if omitted.

    Returns
    -------
    dict
        Per controller (``ftac``, ``ftac identifying``, ``adaptive``, ``pid``): ``total``, ``plant``,
        ``sensors``, ``observer``, ``law``, ``identifier`` (µs per step; 0 without an identifier) and
        ``run_s`` (wall time of one whole run).
    """
    base = config if config is not None else load_rig_config()
    results: dict[str, dict[str, float]] = {}
    print(f"offline runner, {base['reference']['profile']} A={base['reference']['amplitude']:g} rad, "
          f"control {base['controller']['control_rate']:g} Hz, RK4 {base['plant']['integration_rate']:g} Hz; "
          f"best of {repeat}")
    print(f"  {'controller':<18}{'total':>9}{'plant':>9}{'sensors':>9}{'observer':>10}{'law':>9}{'identifier':>12}"
          f"{'run [s]':>10}   (µs per step)")
    # The identifying adaptation's row: the law's column is the law given the identified plant, the
    # identifier's its updates alone (the guard runs both each step).
    for name, kind, adaptation in (("ftac", "ftac", "paper"), ("ftac identifying", "ftac", "identifying"),
                                   ("adaptive", "adaptive", "paper"), ("pid", "pid", "paper")):
        config_k = {**base, "controller": {**base["controller"], "controller_type": kind,
                                           "adaptation": adaptation}}
        rig = build_rig(config_k)
        record = None

        def whole():
            nonlocal record
            record = run_closed_loop(rig)

        run_s = _best(whole, repeat)
        n = len(record.t)
        dt = rig.reference.dt
        u = record.u.tolist()
        x = [tuple(row) for row in record.x.tolist()]
        x_hat = [tuple(row) for row in record.x_hat.tolist()]
        hall_in = record.hall.tolist()
        x1m = record.x1_measured.tolist()
        samples = [rig.reference.sample(k)[:5] for k in range(n)]

        def plant_only():
            rig.plant.reset()
            for k in range(n):
                rig.plant.step(u[k], dt)

        hall, push_rod = build_hall(config_k["plant"]), build_push_rod(config_k["plant"])

        def sensors_only():
            push_rod.reset()
            for k in range(n):
                hall.measure(x[k][2])
                push_rod.measure(k * dt, x[k][0])

        def observer_only():
            rig.observer.reset()
            prev = 0.0
            for k in range(n):
                rig.observer.update(prev, hall_in[k], x1m[k])
                prev = u[k]

        def law_only():
            rig.law.reset()
            for k in range(n):
                rig.law.step(k * dt, x_hat[k], samples[k])

        identifier = getattr(rig.law, "identifier", None)

        def identifier_only():
            identifier.reset()
            prev = 0.0
            for k in range(n):
                identifier.update(k * dt, prev, hall_in[k], x1m[k])
                prev = u[k]

        parts = [("plant", plant_only), ("sensors", sensors_only), ("observer", observer_only), ("law", law_only)]
        if identifier is not None:
            parts.append(("identifier", identifier_only))
        per_step = {part: _best(fn, repeat) / n * 1e6 for part, fn in parts}
        per_step.setdefault("identifier", 0.0)
        per_step["total"] = run_s / n * 1e6
        per_step["run_s"] = run_s
        results[name] = per_step
        print(f"  {name:<18}{per_step['total']:>9.1f}{per_step['plant']:>9.1f}{per_step['sensors']:>9.1f}"
              f"{per_step['observer']:>10.1f}{per_step['law']:>9.1f}{per_step['identifier']:>12.1f}{run_s:>10.3f}")
    return results
