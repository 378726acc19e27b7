"""The process's peak memory, for the figures of long runs (registration, datasets, benchmarks)."""

from __future__ import annotations

__all__ = ["peak_rss_mb"]


def peak_rss_mb() -> float:
    """The process's peak resident memory, MB: VmHWM of /proc/self/status (Linux; getrusage's figure would include
    the parent's peak, inherited at fork), else getrusage's (macOS, in bytes there), else 0."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1 << 20)
    except (ImportError, OSError):
        return 0.0
