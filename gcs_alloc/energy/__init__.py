"""Energy: each vehicle's consumption model, learned online, and the chance it comes home with its
reserve (a pure package: no I/O). The routes read it; see ``energy.model``."""

from gcs_alloc.energy.model import (
    EnergyModel,
    EnergyPrior,
    RouteEnergy,
    max_route_distance_m,
    route_energy,
)

__all__ = ["EnergyModel", "EnergyPrior", "RouteEnergy", "max_route_distance_m", "route_energy"]
