# Registration scores to measurements (schema: geoloc.calibration.CalibrationConfig; paper III-F).
# sharpness and cov_scale are fitted on the validation towns of configs/train/default.yaml for the shipped model:
#   python benchmarks/bench_calibration.py --fit
sharpness: 100.0
cov_scale: 0.221
floor_scale: 1.0              # the grid's resolution (mpp^2/12 per axis, the rotation step's width^2/12) times this
unmeasured_spread: 0.25       # a direction spreading over more than this share of a uniform draw is not measured
rival_ratio: 0.1              # a second mode at least this likely (and rival_distance_m away) is not measured
rival_distance_m: 2.0
max_translation_sigma_m: 3.0  # reject: the best-measured translation direction is less sure than this
min_prominence: 0.3           # reject: the best score stands less than this above the volume's median (fitted)
max_mahalanobis_sq: 16.27     # reject: z this far from the prior (chi2 99.9 %, 3 dof)
separate_heading: false       # judge translation and heading spreads apart (measured, see README)
z_from: likelihood            # likelihood (the frame's own mode) | map (the posterior's, the paper's)
