"""Planning: the uniqueness graph (offline), targets, OMPL paths, policies, information gain,
and the M3P receding-horizon planner (paper IV)."""
