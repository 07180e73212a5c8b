"""Learning and estimation: the affine oracle (eq. 5), the dual EKF (eq. 19–25), the Luenberger
observer, and the :class:`~lbmpc.learning.observer.Estimator` protocol they share."""
