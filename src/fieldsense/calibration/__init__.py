"""Learning the model from data: variogram fits, the sensor's PSF, thermal-camera ground truth."""
