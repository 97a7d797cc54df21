"""Case ``design``: one prediction and a greedy design over 2000 candidates, timed."""

from __future__ import annotations

import os
import time

import numpy as np

from pipeline.bench.common import row

DESIGN_PREDICTION_TARGET_S, DESIGN_GREEDY_TARGET_S = 0.2, 10.0


def bench_design(quick: bool) -> list[dict]:
    """The expected information of the sample layout (3 tests of 732 markers, 55/40): one
    prediction; greedy D- and A-optimal (alpha1) designs of 732 markers from 2000
    candidates, candidate information included. Speed targets, printed here (no error
    figure: the predictions' accuracy is benchmarks/bench_design.py's)."""
    from pipeline.model.design.advice import candidate_grid, candidate_information, greedy_design, target_weights
    from pipeline.model.design.information import ModelPoint, TestPlan, predict
    from pipeline.model.synthetic import Layout, pool_tests, simulate_test, table1_schemes

    spec, layout = table1_schemes()[0], Layout()
    obs = pool_tests([simulate_test(spec, r + 1, layout, np.random.default_rng([15, r])) for r in range(3)],
                     layout, spec.dip_deg)
    plans = [TestPlan(obs.x[obs.test_index == t], obs.z[obs.test_index == t], obs.ln_cum[t]) for t in range(3)]
    point = ModelPoint(spec.params, layout.sigma)
    times = []
    for _ in range(3 if quick else 7):
        t0 = time.perf_counter()
        predict(plans, point)
        times.append(time.perf_counter() - t0)
    rows = [row("design", "prediction", None, obs.x.size, float(np.median(times)), None,
                target=f"<= {DESIGN_PREDICTION_TARGET_S} s", target_met=bool(np.median(times) <= DESIGN_PREDICTION_TARGET_S))]
    p = spec.params
    for criterion, weights in (("greedy_D", None), ("greedy_A_alpha1", target_weights({"alpha1": 0.1}, point))):
        t0 = time.perf_counter()
        cx, cz = candidate_grid(0.5, 6.0, 4.5, 25, 80, p.z_l, p.cot_dip)
        infos = candidate_information(cx, cz, plans[0].ln_cum, point)
        greedy_design(infos, plans[0].x.size, weights)
        seconds = time.perf_counter() - t0
        rows.append(row("design", criterion, None, cx.size, seconds, None, budget=int(plans[0].x.size),
                        target=f"<= {DESIGN_GREEDY_TARGET_S} s", target_met=bool(seconds <= DESIGN_GREEDY_TARGET_S)))
    for r in rows:
        verdict = "MET" if r["target_met"] else "MISSED"
        print(f"target {verdict}: design {r['method']} {r['target']}: {r['seconds']:.3f} s "
              f"({r['n_points']} {'markers' if r['method'] == 'prediction' else 'candidates'}), "
              f"load average {os.getloadavg()[0]:.2f}")
        r["design_target"] = r.pop("target")  # reported here, not by report_targets
    return rows
