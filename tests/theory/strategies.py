"""Hypothesis strategies for the model's parameter boxes."""

from hypothesis import strategies as st

from pipeline.model.theory import TwoZoneParams


def params(alpha=(0.05, 3.0), beta=(1e-3, 1e3), f=(0.1, 10.0), z_l=(1e-3, 1e2), dip=(30.0, 90.0)):
    """TwoZoneParams with every value drawn from the given closed ranges."""

    def fl(lo, hi):
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)

    return st.builds(
        TwoZoneParams,
        alpha=fl(*alpha),
        beta=fl(*beta),
        alpha1=fl(*alpha),
        beta1=fl(*beta),
        f=fl(*f),
        z_l=fl(*z_l),
        dip_deg=st.one_of(fl(*dip), st.just(90.0)),
    )


# a point (x, z) of the stress box: |x| <= 1e3, 1e-9 <= z <= 1e3 (lengths in the parameters' unit)
stress_point = st.tuples(st.floats(-1e3, 1e3), st.floats(1e-9, 1e3))

# a box where Q0 stays a modest double and the ODE reference is well conditioned
moderate_params = params(alpha=(0.2, 2.0), beta=(0.05, 10.0), f=(0.5, 5.0), z_l=(0.5, 5.0), dip=(40.0, 90.0))

TABLE1_55_40 = TwoZoneParams(1.427, 0.663, 0.420, 1.027, 3.40, 2.5, 55.0)  # dm, z_l ours
