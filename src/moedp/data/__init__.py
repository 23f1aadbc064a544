"""Datasets: robomimic-layout hdf5 files (and, later, sequence sampling for training).

Nothing in this package imports robosuite: datasets can be read on a machine without it.
"""
