"""The compiled physics substeps against the vehicle models' own step (bit for bit)."""

import numpy as np
import pytest

from shoal.fastphysics import Physics, _agrees, physics_for
from shoal.vehicles import IdealVehicle, TrackerVehicle, VehicleConfig, VehicleState, make_vehicle


@pytest.mark.parametrize("model", ["tracker", "ideal"])
@pytest.mark.parametrize(
    "limits", [{}, {"max_speed": 0.5, "max_acceleration": 0.7}, {"max_speed": 6.0}]
)
def test_kernels_reproduce_the_models(model, limits):
    config = VehicleConfig(model=model, **limits)
    cls = {"tracker": TrackerVehicle, "ideal": IdealVehicle}[model]
    assert _agrees(cls, config)
    assert physics_for(make_vehicle(config, 4)).compiled


@pytest.mark.parametrize("model", ["tracker", "ideal"])
def test_a_long_run_matches_bit_for_bit(model):
    config = VehicleConfig(model=model)
    rng = np.random.default_rng(7)
    n = 200
    ref, mine = make_vehicle(config, n), make_vehicle(config, n)
    fast, slow = physics_for(mine), Physics(ref)
    a = VehicleState.at_rest(rng.uniform(-20, 20, (n, 3)))
    b = a.copy()
    alt = a.position[:, 2].copy()
    for k in range(60):
        target = a.position + rng.normal(0, 1.0 if k % 7 else 6.0, (n, 3))
        ref.set_reference(a, target, 0.1)
        mine.set_reference(b, target, 0.1)
        a = slow.advance(a, 10, 0.01, alt if k % 2 else None)
        b = fast.advance(b, 10, 0.01, alt if k % 2 else None)
        assert np.array_equal(a.position, b.position)
        assert np.array_equal(a.velocity, b.velocity)
        assert np.array_equal(a.acceleration, b.acceleration)


def test_unknown_models_step_themselves():
    class Odd(IdealVehicle):
        pass

    assert not physics_for(Odd(VehicleConfig(model="ideal"), 3)).compiled
