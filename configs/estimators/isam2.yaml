# Online fixed-lag iSAM2 (factors.isam2); schema: factors.config.Isam2EstimatorConfig. See docs/estimators.md.
# The graph (IMU noise, priors, measurement factor, constraints) is configs/estimators/graph.yaml, shared with
# batch.yaml; a `graph:` section here would override it for isam2 only.
isam2:
  lag_s: 5.0                          # fixed-lag window; 0 keeps every state (unbounded cost)
  relinearize_threshold: 0.01
  relinearize_skip: 10                # relinearize every 10th update (GTSAM's default and its example's): 3.4x
                                      # less per update on the KITTI logs, the same tracks (README, Speed)
  extra_updates: 0
  factorization: QR                   # QR | CHOLESKY
  causal_covariance: true
  smoothed_covariance: false
  fallback_cov_inflation: 4.0
  gate: true                          # leave out measurements beyond the chi-square gate of the prediction
  gate_probability: 0.9999
  reset_after_s: 5.0                  # nothing accepted for 5 s: accept measurements until they
  recovered_after_s: 1.0              # have passed the gate for 1 s
  reseed_yaw_sigma_deg: 5.0           # heading sigma of a re-seeded state whose measurement has no yaw
