"""SQL views over the analysis tables (portable SQL); columns documented in docs/views.md.

``scheme_fit_all``: every fit, pooled (``test_id`` NULL, ``repetition`` NULL) or of one
repetition, every method. ``scheme_fit``: one row per scheme, the default method's pooled
fit. ``iez_point``: experimental and theoretical IEZ boundary points. ``iez_agreement``:
experimental against theoretical IEZ per scheme, method and draw height.
``suspect_marker`` (V2): markers a robust fit believes misread or lost.
"""

from __future__ import annotations

_FIT_COLUMNS = """
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    fr.method AS method,
    t.test_id AS test_id,
    t.repetition AS repetition,
    fr.length_unit AS length_unit,
    fr.n_tests AS n_tests,
    fr.n_markers AS n_markers,
    fr.n_drawn AS n_drawn,
    fr.z_l AS z_l,
    fr.z_l_source AS z_l_source,
    fr.z_l_low AS z_l_low,
    fr.z_l_high AS z_l_high,
    fr.alpha AS alpha, fr.alpha_se AS alpha_se, fr.alpha_ci_low AS alpha_ci_low, fr.alpha_ci_high AS alpha_ci_high,
    fr.beta AS beta, fr.beta_se AS beta_se, fr.beta_ci_low AS beta_ci_low, fr.beta_ci_high AS beta_ci_high,
    fr.r_a AS r_a,
    fr.alpha1 AS alpha1, fr.alpha1_se AS alpha1_se, fr.alpha1_ci_low AS alpha1_ci_low,
    fr.alpha1_ci_high AS alpha1_ci_high,
    fr.beta1 AS beta1, fr.beta1_se AS beta1_se, fr.beta1_ci_low AS beta1_ci_low, fr.beta1_ci_high AS beta1_ci_high,
    fr.f AS f, fr.f_se AS f_se, fr.f_ci_low AS f_ci_low, fr.f_ci_high AS f_ci_high,
    fr.r_b AS r_b,
    fr.sigma AS sigma, fr.sigma_se AS sigma_se, fr.sigma_ci_low AS sigma_ci_low, fr.sigma_ci_high AS sigma_ci_high,
    fr.status AS status,
    EXISTS (SELECT 1 FROM test ts WHERE ts.scheme_id = fr.scheme_id AND ts.stale = TRUE) AS stale,
    fr.message AS message,
    fr.is_default AS is_default,
    fr.seconds AS seconds,
    fr.code_version AS code_version,
    fr.created_at AS created_at
FROM fit_result fr
JOIN scheme s ON s.id = fr.scheme_id
LEFT JOIN test t ON t.id = fr.test_pk"""

SCHEME_FIT_ALL_V1 = "CREATE VIEW scheme_fit_all AS\nSELECT" + _FIT_COLUMNS + "\n"

SCHEME_FIT_V1 = ("CREATE VIEW scheme_fit AS\nSELECT" + _FIT_COLUMNS
                 + "\nWHERE fr.test_pk IS NULL AND fr.is_default = TRUE\n")

IEZ_POINT_V1 = """
CREATE VIEW iez_point AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    p.source AS source,
    p.method AS method,
    t.test_id AS test_id,
    p.height_m AS height_m,
    p.z_m AS z_m,
    p.x_left_m AS x_left_m,
    p.x_right_m AS x_right_m,
    p.q_f_m2 AS q_f_m2
FROM iez_boundary_point p
JOIN scheme s ON s.id = p.scheme_id
LEFT JOIN test t ON t.id = p.test_pk
"""

IEZ_AGREEMENT_V1 = """
CREATE VIEW iez_agreement AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    c.method AS method,
    c.height_m AS height_m,
    c.n_levels AS n_levels,
    c.mean_distance_m AS mean_distance_m,
    c.max_distance_m AS max_distance_m,
    c.overlap AS overlap
FROM iez_comparison c
JOIN scheme s ON s.id = c.scheme_id
"""

ANALYSIS_VIEWS_V1 = (
    ("scheme_fit_all", SCHEME_FIT_ALL_V1),
    ("scheme_fit", SCHEME_FIT_V1),
    ("iez_point", IEZ_POINT_V1),
    ("iez_agreement", IEZ_AGREEMENT_V1),
)


# V2 (schema 0003): a ``scheme`` label column after ``ore_width_m`` in every view; the fit
# views gain the contamination estimates and the failed checks; ``suspect_marker`` is new.
_FIT_COLUMNS_V2 = _FIT_COLUMNS.replace(
    "    s.ore_width_m AS ore_width_m,\n", "    s.ore_width_m AS ore_width_m,\n    s.label AS scheme,\n", 1
).replace(
    "    fr.status AS status,\n",
    """    fr.p_misread AS p_misread, fr.p_misread_se AS p_misread_se, fr.p_misread_ci_low AS p_misread_ci_low,
    fr.p_misread_ci_high AS p_misread_ci_high,
    fr.p_lost AS p_lost, fr.p_lost_se AS p_lost_se, fr.p_lost_ci_low AS p_lost_ci_low,
    fr.p_lost_ci_high AS p_lost_ci_high,
    fr.status AS status,
    fr.failed_checks AS failed_checks,
""", 1)

SCHEME_FIT_ALL_V2 = "CREATE VIEW scheme_fit_all AS\nSELECT" + _FIT_COLUMNS_V2 + "\n"

SCHEME_FIT_V2 = ("CREATE VIEW scheme_fit AS\nSELECT" + _FIT_COLUMNS_V2
                 + "\nWHERE fr.test_pk IS NULL AND fr.is_default = TRUE\n")

IEZ_POINT_V2 = IEZ_POINT_V1.replace(
    "    s.ore_width_m AS ore_width_m,\n", "    s.ore_width_m AS ore_width_m,\n    s.label AS scheme,\n", 1)

IEZ_AGREEMENT_V2 = IEZ_AGREEMENT_V1.replace(
    "    s.ore_width_m AS ore_width_m,\n", "    s.ore_width_m AS ore_width_m,\n    s.label AS scheme,\n", 1)

# The suspect markers of every pooled fit that models contamination (``method`` says
# which fit; ``is_default`` marks the scheme's default fit).
SUSPECT_MARKER_V1 = """
CREATE VIEW suspect_marker AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    t.test_id AS test_id,
    sm.marker_id AS marker_id,
    m.x0_m AS x0_m,
    m.z0_m AS z0_m,
    fr.method AS method,
    fr.is_default AS is_default,
    sm.kind AS kind,
    sm.recorded_step AS recorded_step,
    sm.expected_step_low AS expected_step_low,
    sm.expected_step_high AS expected_step_high,
    sm.probability AS probability
FROM suspect_marker_row sm
JOIN fit_result fr ON fr.id = sm.fit_id
JOIN scheme s ON s.id = fr.scheme_id
JOIN test t ON t.id = sm.test_pk
LEFT JOIN marker m ON m.test_pk = sm.test_pk AND m.marker_id = sm.marker_id
WHERE fr.test_pk IS NULL
"""

ANALYSIS_VIEWS_V2 = (
    ("scheme_fit_all", SCHEME_FIT_ALL_V2),
    ("scheme_fit", SCHEME_FIT_V2),
    ("iez_point", IEZ_POINT_V2),
    ("iez_agreement", IEZ_AGREEMENT_V2),
    ("suspect_marker", SUSPECT_MARKER_V1),
)

# schema 0004: every flow law fitted to a scheme, ranked (pipeline.analysis.comparison, docs/laws.md)
MODEL_COMPARISON_V1 = """
CREATE VIEW model_comparison AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    lf.model AS model,
    lf.n_parameters AS n_parameters,
    lf.loglik AS loglik,
    lf.aic AS aic,
    lf.bic AS bic,
    lf.delta_aic AS delta_aic,
    lf.akaike_weight AS akaike_weight,
    lf.preferred AS preferred,
    lf.lrt_against AS lrt_against,
    lf.lrt_p_value AS lrt_p_value,
    lf.status AS status,
    lf.message AS message
FROM law_fit lf
JOIN scheme s ON s.id = lf.scheme_id
"""

COMPARISON_VIEWS_V1 = (("model_comparison", MODEL_COMPARISON_V1),)


# V3 (schema 0009): the fit views say how much of the fit's IEZ lies beyond the ore body's
# walls (``beyond_wall_share``, the largest share over the draw heights; NULL when the
# tests do not say where the walls are), ``iez_agreement`` gives it per draw height, and
# ``model_comparison`` names the law a law cannot be told apart from (``indistinct_from``).
_FIT_COLUMNS_V3 = _FIT_COLUMNS_V2.replace(
    "    fr.failed_checks AS failed_checks,\n",
    "    fr.failed_checks AS failed_checks,\n    fr.beyond_wall_share AS beyond_wall_share,\n", 1)

SCHEME_FIT_ALL_V3 = "CREATE VIEW scheme_fit_all AS\nSELECT" + _FIT_COLUMNS_V3 + "\n"

SCHEME_FIT_V3 = ("CREATE VIEW scheme_fit AS\nSELECT" + _FIT_COLUMNS_V3
                 + "\nWHERE fr.test_pk IS NULL AND fr.is_default = TRUE\n")

IEZ_AGREEMENT_V3 = IEZ_AGREEMENT_V2.replace(
    "    c.overlap AS overlap\n", "    c.overlap AS overlap,\n    c.beyond_wall_share AS beyond_wall_share\n", 1)

ANALYSIS_VIEWS_V3 = (
    ("scheme_fit_all", SCHEME_FIT_ALL_V3),
    ("scheme_fit", SCHEME_FIT_V3),
    ("iez_point", IEZ_POINT_V2),
    ("iez_agreement", IEZ_AGREEMENT_V3),
    ("suspect_marker", SUSPECT_MARKER_V1),
)

MODEL_COMPARISON_V2 = MODEL_COMPARISON_V1.replace(
    "    lf.preferred AS preferred,\n", "    lf.preferred AS preferred,\n    lf.indistinct_from AS indistinct_from,\n", 1)

COMPARISON_VIEWS_V2 = (("model_comparison", MODEL_COMPARISON_V2),)


# V4 (schema 0011): a fit is stale when its scheme's tests differ from those it was made from
# (table ``analysed_test``): a test added, replaced (its content) or gone; ``test.stale``
# (set when a test is replaced) still counts.
STALE_V1 = "    EXISTS (SELECT 1 FROM test ts WHERE ts.scheme_id = fr.scheme_id AND ts.stale = TRUE) AS stale,\n"
STALE_V2 = """    (EXISTS (SELECT 1 FROM test ts WHERE ts.scheme_id = fr.scheme_id AND (ts.stale = TRUE OR NOT EXISTS (
        SELECT 1 FROM analysed_test a WHERE a.scheme_id = ts.scheme_id AND a.test_id = ts.test_id
            AND a.content_sha256 = ts.content_sha256)))
     OR EXISTS (SELECT 1 FROM analysed_test a WHERE a.scheme_id = fr.scheme_id AND NOT EXISTS (
        SELECT 1 FROM test ts WHERE ts.scheme_id = a.scheme_id AND ts.test_id = a.test_id))) AS stale,
"""
assert STALE_V1 in _FIT_COLUMNS_V3
_FIT_COLUMNS_V4 = _FIT_COLUMNS_V3.replace(STALE_V1, STALE_V2, 1)

# V5 (schema 0013): one name each, as the exports have them: the fit's time and time stamp
# with their units (``fit_time_s``, ``created_at_utc``; were ``seconds``, ``created_at``).
_FIT_COLUMNS_V5 = _FIT_COLUMNS_V4.replace("    fr.seconds AS seconds,\n", "    fr.seconds AS fit_time_s,\n", 1).replace(
    "    fr.created_at AS created_at\n", "    fr.created_at AS created_at_utc\n", 1)

SCHEME_FIT_ALL_V4 = "CREATE VIEW scheme_fit_all AS\nSELECT" + _FIT_COLUMNS_V4 + "\n"

SCHEME_FIT_V4 = ("CREATE VIEW scheme_fit AS\nSELECT" + _FIT_COLUMNS_V4
                 + "\nWHERE fr.test_pk IS NULL AND fr.is_default = TRUE\n")

FIT_VIEWS_V3 = (("scheme_fit_all", SCHEME_FIT_ALL_V3), ("scheme_fit", SCHEME_FIT_V3))
FIT_VIEWS_V4 = (("scheme_fit_all", SCHEME_FIT_ALL_V4), ("scheme_fit", SCHEME_FIT_V4))

SCHEME_FIT_ALL_V5 = "CREATE VIEW scheme_fit_all AS\nSELECT" + _FIT_COLUMNS_V5 + "\n"

SCHEME_FIT_V5 = ("CREATE VIEW scheme_fit AS\nSELECT" + _FIT_COLUMNS_V5
                 + "\nWHERE fr.test_pk IS NULL AND fr.is_default = TRUE\n")

assert "fit_time_s" in _FIT_COLUMNS_V5 and "created_at_utc" in _FIT_COLUMNS_V5
FIT_VIEWS_V5 = (("scheme_fit_all", SCHEME_FIT_ALL_V5), ("scheme_fit", SCHEME_FIT_V5))
