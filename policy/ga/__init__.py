"""Genetic algorithm over a racer's per-section (vel, acc, dist) triples (seeds 000 and 001).

:mod:`.core` is the pure algorithm (genes, selection, crossover, mutation; the RNG is passed
in); :mod:`.tune` evaluates genes as races in the in-process runner on a local process pool
or on Ray, with early termination, checkpoints and the report; :mod:`.cli` is
``mavrace tune ga``.
"""
