"""Thin command-line entry points: parse config, build objects, call the library, write artifacts."""
