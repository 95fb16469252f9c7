"""The paper's quadrotor: parameters, dynamics, integrators, motors and sensors."""

from quadrl.sim.motors import MotorDelay, normalized_to_rpm, rpm_to_normalized, saturate_rpm
from quadrl.sim.reference import ReferenceSimulator
from quadrl.sim.sensors import SensorNoise
from quadrl.sim.simulator import DEFAULT_SUBSTEP_S, Simulator
from quadrl.sim.vehicle import (
    DISTRIBUTIONS,
    GRAVITY,
    HOVER_RPM_FIXED,
    MAX_RPM,
    Vehicles,
    fixed_vehicle,
    get_distribution,
    sample_vehicles,
)

__all__ = [
    "DEFAULT_SUBSTEP_S",
    "DISTRIBUTIONS",
    "GRAVITY",
    "HOVER_RPM_FIXED",
    "MAX_RPM",
    "MotorDelay",
    "ReferenceSimulator",
    "SensorNoise",
    "Simulator",
    "Vehicles",
    "fixed_vehicle",
    "get_distribution",
    "normalized_to_rpm",
    "rpm_to_normalized",
    "sample_vehicles",
    "saturate_rpm",
]
