"""The Gaussian-process model: covariances, random fields, posteriors (dense and spectral),
priors from a configuration, and fusing tables of readings."""
