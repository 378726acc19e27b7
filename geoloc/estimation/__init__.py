"""State estimation: the estimator interface and the paper's EKF (CTRA)."""
