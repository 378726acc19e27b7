"""GTSAM factors, graphs and smoothers for geoloc: noise models, IMU preintegration, the registration factor,
weak constraints, graph building, online iSAM2 and batch smoothing. It imports only geoloc's types, geometry and
estimation interface (the interface, its registry and gating; tests/test_layering.py checks), and registers its
estimators in that registry through the ``geoloc.estimators`` entry point (:mod:`factors.specs`)."""
