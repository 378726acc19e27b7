"""Readers of drives in real formats (KITTI-360, KITTI raw, generic CSV) and writers of outputs."""
