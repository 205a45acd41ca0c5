# The temper calibrated from the scans (m3p.belief.calibration) and the entropy-rate objective on
# Alg. 2's targets alone (no local motions: the planning cost of the defaults); docs/results.md
# lists its command (not yet re-run with the certificate)
tracker: {temper_model: calibrated}
planner: {objective: entropy_rate}
