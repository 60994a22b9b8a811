"""Perception evaluation: metrics (:mod:`~harvest.eval.metrics`, with
:mod:`~harvest.eval.coaxiality`), the dataset evaluation behind `harvest evaluate`
(:mod:`~harvest.eval.evaluate`) and plots (:mod:`~harvest.eval.plots`).
"""
