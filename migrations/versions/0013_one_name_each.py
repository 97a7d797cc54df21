"""One name each: the views name the fit time, the fit's time stamp and a test's ingest time
as the exports do, with their units: ``scheme_fit`` and ``scheme_fit_all`` at V5
(``fit_time_s``, ``created_at_utc`` for ``seconds``, ``created_at``), ``test_summary`` at V3
(``ingested_at_utc`` for ``ingested_at``); docs/views.md.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-18 19:40:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

from models.analysis_views import SCHEME_FIT_ALL_V4, SCHEME_FIT_ALL_V5, SCHEME_FIT_V4, SCHEME_FIT_V5
from models.views import TEST_SUMMARY_V2, TEST_SUMMARY_V3, drop_view_sql

revision: str = '0013'
down_revision: str | Sequence[str] | None = '0012'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

BEFORE = (("test_summary", TEST_SUMMARY_V2), ("scheme_fit_all", SCHEME_FIT_ALL_V4), ("scheme_fit", SCHEME_FIT_V4))
AFTER = (("test_summary", TEST_SUMMARY_V3), ("scheme_fit_all", SCHEME_FIT_ALL_V5), ("scheme_fit", SCHEME_FIT_V5))


def _replace(old, new) -> None:
    for name, _ in reversed(old):
        op.execute(drop_view_sql(name))
    for _, create_sql in new:
        op.execute(create_sql)


def upgrade() -> None:
    _replace(BEFORE, AFTER)


def downgrade() -> None:
    _replace(AFTER, BEFORE)
