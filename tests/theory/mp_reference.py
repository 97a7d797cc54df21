"""The closed forms of docs/theory.md evaluated verbatim in 50-digit arithmetic (mpmath)."""

import mpmath as mp

from pipeline.model.theory import TwoZoneParams


def ln_q0_mp(x0: float, z0: float, p: TwoZoneParams, digits: int = 50) -> float:
    with mp.workdps(digits):
        x0, z0 = mp.mpf(x0), mp.mpf(z0)
        a, b, a1, b1, f, zl = (mp.mpf(v) for v in (p.alpha, p.beta, p.alpha1, p.beta1, p.f, p.z_l))
        cot = mp.mpf(0) if p.dip_deg == 90.0 else 1 / mp.tan(mp.radians(mp.mpf(p.dip_deg)))

        def q_a(x, z):  # zone A closed form
            return 2 / (a + 2) * mp.sqrt(mp.pi * b) * z ** (a / 2 + 1) * mp.exp(x**2 / (b * z**a))

        if z0 <= zl:
            return float(mp.log(q_a(x0, z0)))
        s0 = x0 - (z0 - zl) * cot
        x_l = s0 * (zl / z0) ** (a1 / 2)
        q_b = (f * mp.sqrt(mp.pi * b1) * 2 / (a1 + 2) * (z0 ** (a1 / 2 + 1) - zl ** (a1 / 2 + 1))
               * mp.exp(s0**2 / (b1 * z0**a1)))
        return float(mp.log(q_a(x_l, zl) + q_b))
