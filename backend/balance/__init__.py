"""JIMI's balance controller (seed 000, part III): sinusoidal vertical GRF, the centroidal
angular momentum rule through the horizontal GRF, and leg swing in flight, on the stance and
flight inverse dynamics; touchdown and lift-off from the boards' spring torques; a state
estimator that fuses late motion-capture frames with the boards' joint data by timestamp.

See docs/balance-controller.md for the conventions and the figure.
"""

from backend.balance.controller import ControlOutput, HopController
from backend.balance.errors import BalanceError
from backend.balance.estimator import EstimatorGains, StateEstimator
from backend.balance.gait import GaitParams, HopCommand
from backend.balance.state import JointSample, MocapSample, Phase, RobotState

__all__ = [
    "BalanceError",
    "ControlOutput",
    "EstimatorGains",
    "GaitParams",
    "HopCommand",
    "HopController",
    "JointSample",
    "MocapSample",
    "Phase",
    "RobotState",
    "StateEstimator",
]
