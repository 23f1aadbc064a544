"""Demonstrations: the start of the pipeline (the hdf5 format itself: moedp.data.hdf5).

collect.py  a task's scripted expert -> the successful episodes in a robomimic-layout hdf5 (`moedp collect`)
replay.py   a file's stored states replayed: obs check and video (`moedp replay`)
"""
