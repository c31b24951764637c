"""Scripted batch grasps: plan files, trial expansion, parallel resumable runs, reports.

``plan`` reads and validates a TOML plan; ``trials`` expands it into trials (object x height x
predictor x controller x condition x repeat); ``predictors`` prepares targets (trained or
loaded networks, taught grasps, the simulated operator); ``runner`` runs trials on a process
pool or a Ray cluster into a :class:`~handctl.experiments.results.ResultStore`; ``report``
turns stored results into markdown tables and PNGs.
"""
