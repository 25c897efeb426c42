"""Vehicle dynamics measured in the simulator, checked against ride-engineering bands."""

import numpy as np
import pytest

from sim.modes import free_decay, vehicle_modes
from sim.vehicle import CORNERS, VEHICLES, G, get_vehicle


@pytest.mark.parametrize("name", sorted(VEHICLES))
def test_free_decay_bounce_and_wheel_hop_in_passenger_car_bands(name):
    modes = vehicle_modes(VEHICLES[name])
    assert 1.0 <= modes["bounce"].freq_hz <= 1.5
    assert 10.0 <= modes["wheel_hop"].freq_hz <= 15.0
    # Passenger-car body damping ratios are 0.2-0.4.
    assert 0.15 <= modes["bounce"].damping_ratio <= 0.45


def test_sedan_matches_table_one_of_the_paper():
    v = get_vehicle("sedan")
    assert v.mass_kg == 1920 and v.com == (0.1, -0.2)
    assert v.camera_pos == (2.5, 0.0, 1.0) and v.imu_pos == (0.0, 0.0, 0.0)
    assert v.travel_m == 0.075


def test_car_at_rest_stays_at_equilibrium_and_reads_plus_g():
    from sim.drive import DriveSpec, SimConfig, run_drive
    from sim.modes import flat_road
    from sim.road import RoadConfig
    from sim.scene import SceneConfig
    from sim.vehicle import Camera

    spec = DriveSpec(vehicle=get_vehicle("suv"), speed_mps=0.0, duration_s=2.0, seed=0)
    r = run_drive(spec, Camera(), SimConfig(), RoadConfig(), SceneConfig(), road=flat_road())
    np.testing.assert_allclose(r.imu.acc_z, G, atol=0.02)
    np.testing.assert_allclose(r.imu.cam_acc_z, G, atol=0.02)
    np.testing.assert_allclose(r.imu[["acc_x", "acc_y", "gyro_x", "gyro_y"]], 0.0, atol=0.02)
    for c in CORNERS:
        assert abs(r.truth[f"travel_{c}"]).max() < 1e-3
    assert abs(r.truth.heave).max() < 1e-3


def test_free_decay_is_a_decaying_oscillation():
    out = free_decay(get_vehicle("sedan"), body_m=0.03, duration_s=3.0)
    h = out.heave.to_numpy()
    assert h[0] == pytest.approx(0.03, abs=1e-3)
    assert abs(h[-1]) < 0.002
    assert h.min() < -0.005, "an underdamped body overshoots"


def test_unknown_vehicle_names_the_choices():
    with pytest.raises(ValueError, match="compact, sedan, suv"):
        get_vehicle("tank")
