"""drawlab's SQL views, in portable SQL (SQLite and PostgreSQL); columns: docs/views.md.

``test_summary``: one row per stored test (counts, total mass in kg).
``marker_discharge``: one row per marker with the bracket of its discharged quantity:
mass between ``mass_lo_kg`` and ``mass_hi_kg`` (kg), and the same as an area
``q = mass / (bulk_density_kg_m3 * model_thickness_m)`` (m^2). An undrawn marker has
``mass_lo_kg`` = all that was drawn and ``mass_hi_kg`` NULL (right-censored).

Migrations create the views from the versioned SQL below (``*_V1``); a later change adds a
``*_V2`` constant and a migration that drops and recreates the view, so old migrations
keep their SQL. Note for later migrations on SQLite: drop the views before a batch
operation on a table they read, and recreate them afterwards.

``TEST_SUMMARY`` and ``MARKER_DISCHARGE`` are read-only ``Table`` objects for queries
(``select(MARKER_DISCHARGE)``); they live in their own ``MetaData`` so that
``Base.metadata.create_all`` and autogenerate never treat them as tables.
"""

from __future__ import annotations

from sqlalchemy import Boolean, Column, DateTime, Float, Integer, MetaData, String, Table

VIEW_METADATA = MetaData()

TEST_SUMMARY_V1 = """
CREATE VIEW test_summary AS
SELECT
    t.test_id AS test_id,
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    t.repetition AS repetition,
    (SELECT COUNT(*) FROM marker m WHERE m.test_pk = t.id) AS n_markers,
    (SELECT COUNT(m.step) FROM marker m WHERE m.test_pk = t.id) AS n_drawn,
    (SELECT COALESCE(MAX(d.cumulative_mass_kg), 0.0) FROM draw_step d WHERE d.test_pk = t.id)
        AS total_mass_kg,
    t.content_sha256 AS content_sha256,
    t.ingested_at AS ingested_at
FROM test t
JOIN scheme s ON s.id = t.scheme_id
"""

MARKER_DISCHARGE_V1 = """
CREATE VIEW marker_discharge AS
SELECT
    b.test_id AS test_id,
    b.marker_id AS marker_id,
    b.x0_m AS x0_m,
    b.z0_m AS z0_m,
    b.step AS step,
    b.drawn AS drawn,
    b.mass_lo_kg AS mass_lo_kg,
    b.mass_hi_kg AS mass_hi_kg,
    b.mass_lo_kg / b.area_density_kg_m2 AS q_lo_m2,
    b.mass_hi_kg / b.area_density_kg_m2 AS q_hi_m2
FROM (
    SELECT
        t.test_id AS test_id,
        m.marker_id AS marker_id,
        m.x0_m AS x0_m,
        m.z0_m AS z0_m,
        m.step AS step,
        CASE WHEN m.step IS NULL THEN 0 ELSE 1 END AS drawn,
        CASE
            WHEN m.step IS NULL THEN COALESCE(
                (SELECT MAX(d.cumulative_mass_kg) FROM draw_step d WHERE d.test_pk = m.test_pk),
                0.0)
            ELSE COALESCE(prev.cumulative_mass_kg, 0.0)
        END AS mass_lo_kg,
        cur.cumulative_mass_kg AS mass_hi_kg,
        t.bulk_density_kg_m3 * t.model_thickness_m AS area_density_kg_m2
    FROM marker m
    JOIN test t ON t.id = m.test_pk
    LEFT JOIN draw_step cur ON cur.test_pk = m.test_pk AND cur.step = m.step
    LEFT JOIN draw_step prev ON prev.test_pk = m.test_pk AND prev.step = m.step - 1
) b
"""

#: (name, CREATE VIEW statement) in creation order; drop in reverse order.
VIEWS_V1 = (("test_summary", TEST_SUMMARY_V1), ("marker_discharge", MARKER_DISCHARGE_V1))

# V2 (schema 0003): a ``scheme`` label column (``D55-W40``) so nobody joins on float dip
# and width; ``test_summary`` counts the test's ingest warnings; the view ``test_warning``
# (of table ``ingest_warning``) is new.
TEST_SUMMARY_V2 = """
CREATE VIEW test_summary AS
SELECT
    t.test_id AS test_id,
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    t.repetition AS repetition,
    (SELECT COUNT(*) FROM marker m WHERE m.test_pk = t.id) AS n_markers,
    (SELECT COUNT(m.step) FROM marker m WHERE m.test_pk = t.id) AS n_drawn,
    (SELECT COUNT(*) FROM draw_step d WHERE d.test_pk = t.id) AS n_steps,
    (SELECT COALESCE(MAX(d.cumulative_mass_kg), 0.0) FROM draw_step d WHERE d.test_pk = t.id)
        AS total_mass_kg,
    (SELECT COUNT(*) FROM ingest_warning w WHERE w.test_pk = t.id) AS n_warnings,
    t.stale AS stale,
    t.content_sha256 AS content_sha256,
    t.ingested_at AS ingested_at
FROM test t
JOIN scheme s ON s.id = t.scheme_id
"""

MARKER_DISCHARGE_V2 = """
CREATE VIEW marker_discharge AS
SELECT
    b.test_id AS test_id,
    b.scheme AS scheme,
    b.marker_id AS marker_id,
    b.x0_m AS x0_m,
    b.z0_m AS z0_m,
    b.step AS step,
    b.drawn AS drawn,
    b.mass_lo_kg AS mass_lo_kg,
    b.mass_hi_kg AS mass_hi_kg,
    b.mass_lo_kg / b.area_density_kg_m2 AS q_lo_m2,
    b.mass_hi_kg / b.area_density_kg_m2 AS q_hi_m2
FROM (
    SELECT
        t.test_id AS test_id,
        s.label AS scheme,
        m.marker_id AS marker_id,
        m.x0_m AS x0_m,
        m.z0_m AS z0_m,
        m.step AS step,
        CASE WHEN m.step IS NULL THEN 0 ELSE 1 END AS drawn,
        CASE
            WHEN m.step IS NULL THEN COALESCE(
                (SELECT MAX(d.cumulative_mass_kg) FROM draw_step d WHERE d.test_pk = m.test_pk),
                0.0)
            ELSE COALESCE(prev.cumulative_mass_kg, 0.0)
        END AS mass_lo_kg,
        cur.cumulative_mass_kg AS mass_hi_kg,
        t.bulk_density_kg_m3 * t.model_thickness_m AS area_density_kg_m2
    FROM marker m
    JOIN test t ON t.id = m.test_pk
    JOIN scheme s ON s.id = t.scheme_id
    LEFT JOIN draw_step cur ON cur.test_pk = m.test_pk AND cur.step = m.step
    LEFT JOIN draw_step prev ON prev.test_pk = m.test_pk AND prev.step = m.step - 1
) b
"""

TEST_WARNING_V1 = """
CREATE VIEW test_warning AS
SELECT
    s.dip_deg AS dip_deg,
    s.ore_width_m AS ore_width_m,
    s.label AS scheme,
    t.test_id AS test_id,
    w.kind AS kind,
    w.file AS file,
    w.line AS line,
    w.field AS field,
    w.message AS message
FROM ingest_warning w
JOIN test t ON t.id = w.test_pk
JOIN scheme s ON s.id = t.scheme_id
"""

VIEWS_V2 = (("test_summary", TEST_SUMMARY_V2), ("marker_discharge", MARKER_DISCHARGE_V2),
            ("test_warning", TEST_WARNING_V1))


# V3 (schema 0013): the ingest time with its unit in its name, as the export has it.
TEST_SUMMARY_V3 = TEST_SUMMARY_V2.replace("    t.ingested_at AS ingested_at\n", "    t.ingested_at AS ingested_at_utc\n", 1)


def drop_view_sql(name: str) -> str:
    """The portable statement that drops view ``name`` if it exists."""
    return f"DROP VIEW IF EXISTS {name}"


TEST_SUMMARY = Table(
    "test_summary",
    VIEW_METADATA,
    Column("test_id", String),
    Column("dip_deg", Float),  # degrees
    Column("ore_width_m", Float),  # m
    Column("scheme", String),  # label, e.g. D55-W40
    Column("repetition", Integer),
    Column("n_markers", Integer),
    Column("n_drawn", Integer),
    Column("n_steps", Integer),
    Column("total_mass_kg", Float),  # kg
    Column("n_warnings", Integer),
    Column("stale", Boolean),
    Column("content_sha256", String),
    Column("ingested_at_utc", DateTime(timezone=True)),
)

MARKER_DISCHARGE = Table(
    "marker_discharge",
    VIEW_METADATA,
    Column("test_id", String),
    Column("scheme", String),  # label, e.g. D55-W40
    Column("marker_id", String),
    Column("x0_m", Float),  # m
    Column("z0_m", Float),  # m
    Column("step", Integer),  # NULL: never drawn
    Column("drawn", Integer),  # 1 drawn, 0 not drawn
    Column("mass_lo_kg", Float),  # kg
    Column("mass_hi_kg", Float),  # kg; NULL when not drawn
    Column("q_lo_m2", Float),  # m^2
    Column("q_hi_m2", Float),  # m^2; NULL when not drawn
)

__all__ = [
    "MARKER_DISCHARGE",
    "MARKER_DISCHARGE_V1",
    "TEST_SUMMARY",
    "TEST_SUMMARY_V1",
    "TEST_SUMMARY_V3",
    "VIEWS_V1",
    "VIEWS_V2",
    "VIEW_METADATA",
    "drop_view_sql",
]
