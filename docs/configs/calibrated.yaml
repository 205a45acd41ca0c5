# The temper calibrated from the scans (m3p.belief.calibration), the entropy-rate objective and
# the local motions; docs/results.md, "The maze with a calibrated temper"
tracker: {temper_model: calibrated}
planner: {objective: entropy_rate, local_motions: true}
