"""Estimation for HypoSEA actuators: observer parameters, the real-time filter, power balance.

- ``params``: ``ObserverParams``, the panel's "HypoSEA Observer" parameters (the belief).
- ``kalman``: ``HypoSeaObserver``, one filter per channel of a board, and ``Estimate``.
- ``power``: ``PowerTerms``, the 13 power terms and the group balances of an estimate.
- ``smoother``: fixed-lag smoothing with the fourth-order central-difference matrix, batch
  (``smooth_run``) and streaming (``FixedLagSmoother``).
- ``identify``: weighted least squares on the balances, each parameter with a 95 % interval.

The formulas of the actuator (deflection, spring torque and energy) live in
``backend.hyposea``; this package only combines them.
"""

from backend.observer.errors import ObserverError
from backend.observer.identify import Identification, Identified, identify, identify_run
from backend.observer.kalman import Estimate, HypoSeaObserver, ObserverTuning
from backend.observer.params import ObserverParams
from backend.observer.power import Closure, PowerTerms, balance_closure, power_terms
from backend.observer.smoother import FixedLagSmoother, smooth_run

__all__ = [
    "Closure",
    "Estimate",
    "FixedLagSmoother",
    "HypoSeaObserver",
    "Identification",
    "Identified",
    "ObserverError",
    "ObserverParams",
    "ObserverTuning",
    "PowerTerms",
    "balance_closure",
    "identify",
    "identify_run",
    "power_terms",
    "smooth_run",
]
