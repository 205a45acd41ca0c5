# The temper calibrated from the scans (m3p.belief.calibration), the entropy-rate objective and
# the local motions; docs/results.md lists its command (not yet re-run with the certificate)
tracker: {temper_model: calibrated}
planner: {objective: entropy_rate, local_motions: true}
