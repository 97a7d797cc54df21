import math

import numpy as np
import pytest

from pipeline.model.theory import TwoZoneParams, log_discharge
from tests.theory.strategies import TABLE1_55_40

GOOD = dict(alpha=1.4, beta=0.66, alpha1=0.42, beta1=1.03, f=3.4, z_l=2.5, dip_deg=55.0)


@pytest.mark.parametrize(
    "name,value",
    [("alpha", 0.0), ("alpha", -1.0), ("beta", 0.0), ("beta1", -2.0), ("f", 0.0), ("z_l", -0.1),
     ("alpha1", 0.0), ("dip_deg", 0.0), ("dip_deg", 90.0001), ("beta", math.nan), ("z_l", math.inf),
     ("alpha", "abc")],
)
def test_out_of_domain_values_are_refused_by_name(name, value):
    with pytest.raises(ValueError, match=name):
        TwoZoneParams(**{**GOOD, name: value})


def test_params_are_immutable_and_hashable():
    p = TwoZoneParams(**GOOD)
    with pytest.raises(AttributeError):
        p.alpha = 2.0  # type: ignore[misc]
    assert hash(p) == hash(TwoZoneParams(**GOOD))


def test_vertical_wall_has_exactly_zero_cotangent():
    assert TwoZoneParams(**{**GOOD, "dip_deg": 90.0}).cot_dip == 0.0
    assert TwoZoneParams(**GOOD).cot_dip == pytest.approx(1 / math.tan(math.radians(55.0)))


def test_changing_length_unit_only_shifts_ln_q0_by_the_area_factor():
    x = np.array([0.0, 0.7, -1.2, 2.0, 0.3])
    z = np.array([0.4, 1.9, 2.5, 3.7, 5.5])
    in_cm = TABLE1_55_40.scaled(10.0)
    np.testing.assert_allclose(
        log_discharge(10 * x, 10 * z, in_cm), log_discharge(x, z, TABLE1_55_40) + 2 * math.log(10.0),
        rtol=0, atol=1e-12,
    )
