"""softbend vision: the bending angle from camera frames. Knows nothing of the rig."""
