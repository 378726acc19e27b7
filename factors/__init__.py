"""GTSAM factors, graphs and smoothers for geoloc (imports geoloc's types and estimator interface only), and
(:mod:`factors.runs`) building any estimator by name, running and evaluating it on a drive (with geoloc's configs,
metrics and writers)."""
