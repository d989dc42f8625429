"""softbend vision: the bending angle from camera frames. Knows nothing of the rig."""

from vision.measure import AngleConfig, AngleResult, AngleTracker, CameraCalibration, measure_angle

__all__ = ["AngleConfig", "AngleResult", "AngleTracker", "CameraCalibration", "measure_angle"]
