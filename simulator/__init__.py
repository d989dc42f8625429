"""softbend simulator: the reduced nonlinear FE model of the actuator. Knows nothing of the rig."""
