"""What the controller's side knows of the craft: sensor suites (`sensors`), the current
estimator (`estimator`) and the reference window re-trimmed for its estimate
(`online_reference`)."""
