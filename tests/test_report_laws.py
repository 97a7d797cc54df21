"""The report says, per scheme, which flow law the markers support (view model_comparison)."""

from __future__ import annotations

from sqlalchemy import text

from pipeline.model.synthetic import table1_schemes
from pipeline.publish.report import build_report
from pipeline.publish.report.document import law_sentence
from tests.labfiles import analysed_database


def section(md: str, title: str) -> str:
    start = md.index(title)
    end = md.find("\n## ", start)
    return md[start:end if end != -1 else None]


def test_every_scheme_states_its_preferred_law_and_lists_every_law(tmp_path):
    from pipeline.store.db import make_engine

    db = analysed_database(tmp_path, [table1_schemes()[0]], repetitions=2)
    engine = make_engine(f"sqlite:///{db}")
    with engine.connect() as c:
        rows = [dict(r._mapping) for r in c.execute(text("SELECT * FROM model_comparison ORDER BY bic"))]
    engine.dispose()
    assert {r["model"] for r in rows} == {"two_zone", "one_zone", "kinematic", "ellipse"}
    preferred = [r["model"] for r in rows if r["preferred"]]
    assert len(preferred) == 1
    html_path, md_path = build_report(f"sqlite:///{db}", tmp_path / "out" / "report")
    md = md_path.read_text()
    part = section(md, "### Which flow law the markers support")
    assert f"Flow law: {preferred[0]} preferred: BIC " in part  # two-zone data: the two-zone law, by BIC
    for model in ("two_zone", "one_zone", "kinematic", "ellipse"):
        assert model in part
    assert "Which flow law the markers support" in html_path.read_text()


def test_the_sentence_names_the_runner_up_and_survives_failed_laws():
    rows = [dict(model="two_zone", status="ok", message="", n_parameters=6, loglik=-100.0, aic=212.0,
                 bic=227.6, akaike_weight=0.12, preferred=False),
            dict(model="one_zone", status="ok", message="", n_parameters=3, loglik=-101.0, aic=208.0,
                 bic=215.8, akaike_weight=0.88, preferred=True),
            dict(model="ellipse", status="failed", message="no fit", n_parameters=2, loglik=None, aic=None,
                 bic=None, akaike_weight=None, preferred=False)]
    sentence = law_sentence(rows)
    assert sentence == "Flow law: one_zone preferred: BIC 11.8 lower than two_zone's (ΔAIC +4.0, Akaike weight 0.880)."
    assert law_sentence([rows[2]]).startswith("Flow law: no law could be fitted (ellipse: no fit)")
