"""Offline pick simulations, verified against the exact ground truth.

:mod:`~harvest.sim.scene` runs one scene; :mod:`~harvest.sim.batch` (entry point
:func:`~harvest.sim.batch.simulate`) runs and resumes a batch on the local process pool or on
Ray (:mod:`~harvest.sim.ray_backend`); :mod:`~harvest.sim.report` writes the summary.
"""
