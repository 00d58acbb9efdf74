import numpy as np
import pytest

import nmpc_jax as nj

# spec §5 table (version 2, the default `delfimx`): V, r [deg/s], u, v, n_c, n_d
TABLE = [
    (1.0, 0.0, 1.00000, 0.0, 50.648, 0.0),
    (1.5, -3.0, 1.49955, 0.03660, 75.641, -11.075),
    (1.0, 1.6, 0.99991, -0.01331, 49.867, 10.033),
]
# version 1 (`delfimx_v1`): u, v are those of version 2, the turning inputs differ
TABLE_V1 = [
    (1.0, 0.0, 1.00000, 0.0, 50.648, 0.0),
    (1.5, -3.0, 1.49955, 0.03660, 74.138, -18.648),
    (1.0, 1.6, 0.99991, -0.01331, 47.994, 16.851),
]


@pytest.mark.parametrize(
    "vehicle, speed, rate, u, v, n_c, n_d",
    [(nj.delfimx, *row) for row in TABLE] + [(nj.delfimx_v1, *row) for row in TABLE_V1],
    ids=[f"v2-{i}" for i in range(3)] + [f"v1-{i}" for i in range(3)],
)
def test_trims_match_spec_table(vehicle, speed, rate, u, v, n_c, n_d):
    t = nj.trim(vehicle(), speed, np.deg2rad(rate))
    np.testing.assert_allclose(t.nu, [u, v, np.deg2rad(rate)], atol=1e-5)
    np.testing.assert_allclose(t.n, [n_c, n_d], atol=1e-3)
    assert float(np.hypot(t.nu[0], t.nu[1])) == pytest.approx(speed, abs=1e-12)


def test_trim_is_an_equilibrium_of_the_saturated_model():
    v = nj.delfimx()
    t = nj.trim(v, 1.5, np.deg2rad(-3.0))
    acc = nj.body_acceleration(v, t.nu, nj.saturate(v, t.n))
    np.testing.assert_allclose(acc, 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "speed, rate, match",
    [
        (1.0, 30.0, "starboard propeller reversed"),
        (1.0, -30.0, "port propeller reversed"),
        (2.5, 0.0, "above n_max"),
        (0.0, 0.0, "speed must be"),
        (-1.0, 0.0, "speed must be"),
        (0.05, 0.0, "outside the linear range"),
    ],
)
def test_infeasible_trims_raise_with_the_limit(speed, rate, match):
    with pytest.raises(nj.InfeasibleTrimError, match=match) as err:
        nj.trim(nj.delfimx(), speed, np.deg2rad(rate))
    assert isinstance(err.value, ValueError)
    assert f"speed={speed:g} m/s" in str(err.value)
