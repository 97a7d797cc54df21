"""The two-zone law of ``pipeline.model.theory`` behind the law interface (no maths of its own).

z_L and the dip are settings of the law object, not parameters: the two-zone fit takes
z_L as given or profiles it (``pipeline.model.fits``). theta = (alpha, beta, alpha1, beta1, f).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.fits.result import FLOW_PARAMETERS, PLAUSIBLE
from pipeline.model.laws.base import FlowLaw, Parameter
from pipeline.model.theory import TwoZoneParams, apex, iez_outline, log_apex_discharge, log_discharge
from pipeline.model.theory.sensitivity import log_discharge_gradient

_UNITS = dict(alpha="1", beta="L**(2-alpha)", alpha1="1", beta1="L**(2-alpha1)", f="1")


@dataclass(frozen=True)
class TwoZone(FlowLaw):
    z_l: float = 1.0  # demarcation level [L]
    dip_deg: float = 90.0  # dip of the upper wall [degrees]

    name = "two_zone"
    parameters = tuple(Parameter(k, _UNITS[k], "log", *PLAUSIBLE[k]) for k in FLOW_PARAMETERS)

    def params(self, theta) -> TwoZoneParams:
        return TwoZoneParams(*np.asarray(theta, float), z_l=self.z_l, dip_deg=self.dip_deg)

    def log_discharge(self, x, z, theta):
        return log_discharge(x, z, self.params(theta))

    def log_discharge_gradient(self, x, z, theta):
        return log_discharge_gradient(x, z, self.params(theta))

    def outline(self, height, z, theta):
        return iez_outline(height, z, self.params(theta))

    def apex(self, height):
        return apex(height, self.params(np.ones(5)))

    def log_apex_discharge(self, height, theta):
        return log_apex_discharge(height, self.params(theta))

    def starts(self):
        return [np.array([1.0, 1.0, 0.5, 1.0, 2.0])]
