"""The two-zone stochastic-medium draw model (Zhang, Tao & Zhu), exact and in log space.

One topic per module: ``params`` (the validated parameter set), ``discharge`` (ln Q0 in
closed form), ``field`` (density and velocity, Eqs. 1-6), ``traces`` (Eqs. 7-8: traces
and the drawn funnel), ``iez`` (the IEZ outline), ``reference`` (the numerical route of
the paper, for tests and benchmarks). Imports numpy and scipy only.
"""

from pipeline.model.theory.discharge import LevelCoefficients, level_coefficients, log_discharge
from pipeline.model.theory.field import density, log_density, trace_slope, velocity
from pipeline.model.theory.iez import apex, iez_outline, log_apex_discharge
from pipeline.model.theory.params import TwoZoneParams
from pipeline.model.theory.reference import log_discharge_reference
from pipeline.model.theory.traces import drawn_funnel, trace_x

__all__ = [
    "LevelCoefficients",
    "TwoZoneParams",
    "apex",
    "density",
    "drawn_funnel",
    "iez_outline",
    "level_coefficients",
    "log_apex_discharge",
    "log_density",
    "log_discharge",
    "log_discharge_reference",
    "trace_slope",
    "trace_x",
    "velocity",
]
