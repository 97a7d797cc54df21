"""drawlab's database schema: tables (ORM) and views. Lengths in m, masses in kg."""

from models.analysis import AnalysedTest, FitResult, IEZBoundaryPoint, IEZComparison, LawFitRow, SuspectMarker
from models.base import NAMING_CONVENTION, Base
from models.design import DesignPredictionRow
from models.forecast import ForecastPoint, ForecastResult
from models.stope import StopeCandidate, StopeLevelRow, StopeResult
from models.tables import (
    ID_MAX_LENGTH,
    RUN_STATUSES,
    RUN_STEP_STATUSES,
    WARNING_KINDS,
    DrawStep,
    Marker,
    PipelineRun,
    RefusedInput,
    RunStep,
    Scheme,
    Test,
    TestWarning,
    scheme_label,
)
from models.validation import HeldoutCheck, MarkerResidual
from models.views import MARKER_DISCHARGE, TEST_SUMMARY

__all__ = [
    "AnalysedTest",
    "Base",
    "FitResult",
    "HeldoutCheck",
    "ForecastPoint",
    "ForecastResult",
    "IEZBoundaryPoint",
    "IEZComparison",
    "LawFitRow",
    "DesignPredictionRow",
    "DrawStep",
    "ID_MAX_LENGTH",
    "MARKER_DISCHARGE",
    "Marker",
    "MarkerResidual",
    "NAMING_CONVENTION",
    "PipelineRun",
    "RUN_STATUSES",
    "RUN_STEP_STATUSES",
    "RefusedInput",
    "RunStep",
    "Scheme",
    "StopeCandidate",
    "StopeLevelRow",
    "StopeResult",
    "SuspectMarker",
    "TEST_SUMMARY",
    "Test",
    "TestWarning",
    "WARNING_KINDS",
    "scheme_label",
]
