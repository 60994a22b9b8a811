"""The plan viewer (a leaf: only the CLI imports it).

Entry point :func:`harvest.viewer.view.view_plan`. :mod:`~harvest.viewer.plan` reads plan.json,
:mod:`~harvest.viewer.scene` builds meshes, :mod:`~harvest.viewer.robot` poses the arm and
:mod:`~harvest.viewer.recorder` records the meshcat scene to static HTML or serves it.
"""
