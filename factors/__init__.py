"""GTSAM factors, graphs and smoothers for geoloc (imports geoloc's types and estimator interface only)."""
