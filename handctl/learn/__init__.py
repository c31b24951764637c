"""Grasp data and the grasp network: the store of taught grasps, training, sweeps, prediction.

Only :mod:`handctl.learn.network` (and modules that import it) pull in torch; the store and
the records are plain Python, so listing or exporting data stays light.
"""
