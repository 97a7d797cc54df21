"""The check ``residuals`` on a law other than two_zone, under its null: its false-alarm rate.

Data from one_zone's own law (the two-zone law with z_L = 50 dm, above every marker, so every
marker is in zone A), the six Table 1 schemes, N seeds each (three repetitions a seed);
one_zone fitted and judged as ``drawlab run`` judges a law of the comparison
(docs/theory.md, *Status of a fit*). Prints each failure and the count.

    python benchmarks/law_residuals_null.py N
"""

import dataclasses, sys
from pipeline.analysis.comparison import fit_law
from pipeline.analysis.heldout import marker_pits, predictor_of_law, uniforms_for
from pipeline.model.laws import make_law
from pipeline.model.stats.structure import check_law_residuals
from pipeline.model.synthetic import Layout, simulated_observations, table1_schemes
n = int(sys.argv[1])
fails = 0; fitted = 0
for k, spec in enumerate(table1_schemes()):
    spec = dataclasses.replace(spec, params=dataclasses.replace(spec.params, z_l=50.0))
    for seed in range(n):
        obs = simulated_observations(spec, Layout(), [1000 * k + 3 * seed + j for j in range(3)])
        lf = fit_law(make_law("one_zone"), obs)
        if not lf.usable: continue
        pred = predictor_of_law(lf)
        _, r, _ = marker_pits(obs, pred, uniforms_for(f"{k}-{seed}", obs.x.size))
        c = check_law_residuals(obs, pred.mu(obs.x, obs.z), lf.estimate, r, suspect_probability=0.5, rng=seed)
        fitted += 1; fails += not c.passed
        if not c.passed: print(k, seed, c.message[:200], flush=True)
print(f"one_zone on its own law (two-zone with z_L = 50 dm, the six Table 1 schemes): {fails} of {fitted} fail residuals")
