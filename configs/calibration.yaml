# Registration scores to measurements (schema: geoloc.calibration.CalibrationConfig; paper III-F).
# sharpness and cov_scale are fitted on the validation towns of configs/train/default.yaml for the shipped model:
#   python benchmarks/bench_calibration.py --fit
sharpness: 150.0
cov_scale: 0.438
max_translation_sigma_m: 5.0
min_score: 0.0
max_mahalanobis_sq: 16.27
z_from: map
