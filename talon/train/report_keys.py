"""Names a Train worker's epoch reports share with the driver's report callback, in a module that imports nothing:
the workers need them without the callback's MLflow client, the controller without the loop's torch."""

RESOLVED_PRECISION_KEY = "optim.precision_resolved"  # the MLflow param: the precision `auto` resolved to on the workers
