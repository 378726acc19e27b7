"""geoloc: geo-tracking a ground vehicle on aerial imagery without GNSS."""

__version__ = "0.1.0"
