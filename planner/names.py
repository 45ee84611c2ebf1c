"""The planner's names, in one place: methods, optimizers and candidate statuses (imported by
the command line without loading the numerical code)."""

METHODS = ("sting", "paper", "thompson", "cubic")
# How the sting method's candidates are deformed: all at once by Gauss-Newton (planner.batch_optimize),
# or one SLSQP run each (planner.optimize), the reference. paper and thompson always use SLSQP:
# their costs are not sums of squares.
OPTIMIZERS = ("batched", "slsqp")
FEASIBLE, NO_CONVERGENCE = "feasible", "no_convergence"
CURVATURE, CURVATURE_RATE, COLLISION = VIOLATIONS = ("curvature", "curvature_rate", "collision")  # precedence
STATUSES = (FEASIBLE, *VIOLATIONS, NO_CONVERGENCE)  # a candidate's status is one of these
