"""The kinematic model (Nedderman & Tuzun 1979): ``one_zone`` with alpha = 1.

Particles diffuse sideways with diffusion length B; the transition density's variance
grows linearly with height, so beta = 4 B [L]. Nested in ``one_zone`` at alpha = 1.
"""

from __future__ import annotations

import numpy as np

from pipeline.model.laws import one_zone
from pipeline.model.laws.base import FlowLaw, Parameter

BETA = Parameter("beta", "L", "log", 1e-6, 1e6)


class Kinematic(FlowLaw):
    name = "kinematic"
    parameters = (BETA,)

    def log_discharge(self, x, z, theta):
        return one_zone.log_discharge(x, z, 1.0, theta[0])

    def log_discharge_gradient(self, x, z, theta):
        mu, grad = one_zone.gradient(x, z, 1.0, theta[0])
        return mu, grad[:, 1:]

    def outline(self, height, z, theta):
        return one_zone.outline(height, z, 1.0, theta[0])

    def starts(self):
        return [np.array([1.0]), np.array([0.1])]
