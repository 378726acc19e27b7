# Batch Levenberg-Marquardt smoothing (factors.batch); schema: factors.config.BatchEstimatorConfig. See docs/estimators.md.
# The graph (IMU noise, priors, measurement factor, constraints) is configs/estimators/graph.yaml, shared with
# isam2.yaml; a `graph:` section here would override it for batch only.
batch:
  max_iterations: 100
  relative_error_tol: 1.0e-5          # relative cost change to stop at (1e-7: 3x the time on 10k poses, same result)
  covariance: true                    # marginal covariances of every pose
  relinearize_passes: 0               # rebuilds of the factors frozen at the start (measurement height and attitude,
                                      # velocity-form directions) around the solution: none from the levelled start
                                      # (the same solution to 1 mm on 10,001 poses); 1 with nonholonomic_form: velocity
  initialization: gated_ekf           # start LM from a gated EKF pass (outliers never become start values) | measurements
  optimizer: lm                       # lm | gnc (graduated non-convexity first; needs no good start)
  gnc_outlier_weight: 0.5             # gnc: a measurement weighted below this at the end is an outlier
