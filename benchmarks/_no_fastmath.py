"""Imported before geoloc (``python -m pytest -p _no_fastmath`` with benchmarks/ on the path, or by
bench_reproducibility's child): every numba kernel is then compiled without fastmath."""

import numba


def _without_fastmath(decorate):
    def wrapped(*args, **kwargs):
        kwargs.pop("fastmath", None)
        return decorate(*args, **kwargs)

    return wrapped


numba.njit = numba.jit = _without_fastmath(numba.njit)
