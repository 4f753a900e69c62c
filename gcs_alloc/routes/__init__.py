"""Routes: each vehicle's ordered list of tasks, chosen all at once (a pure core: no I/O).

``legs`` turns uncertain positions into the expected cost of every leg a route can have;
``solvers`` chooses the routes behind one narrow interface (PyVRP, OR-Tools, the exact optimum
for small problems, and the one-task-at-a-time chaining the daemon did before).
"""

from gcs_alloc.routes.legs import (
    LegCosts,
    RouteTask,
    RouteVehicle,
    leg_costs,
    plan_cost,
    route_cost,
)
from gcs_alloc.routes.solvers import (
    Objective,
    RoutePlan,
    chain_one_at_a_time,
    solve_exact,
    solve_ortools,
    solve_pyvrp,
)

__all__ = ["LegCosts", "Objective", "RoutePlan", "RouteTask", "RouteVehicle", "chain_one_at_a_time",
           "leg_costs", "plan_cost", "route_cost", "solve_exact", "solve_ortools", "solve_pyvrp"]
