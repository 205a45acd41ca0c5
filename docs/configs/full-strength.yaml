# The scans at full strength, the entropy-rate objective and the local motions (README:
# "Every candidate is evaluated"); docs/results.md lists its command (not yet re-run with the certificate)
tracker: {likelihood_temper: 1.0}
planner: {objective: entropy_rate, local_motions: true}
