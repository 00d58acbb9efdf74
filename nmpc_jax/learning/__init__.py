"""Learning through the controller: differentiable solves (`differentiable`), weight tuning
(`tuning`) and model identification (`identification`)."""
