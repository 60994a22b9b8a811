"""One frame -> one pick plan: perception, skeletons, target ranking and the motion stage.

Entry point :func:`harvest.pick.pipeline.plan_pick`, configured by
:class:`harvest.pick.pipeline_config.PipelineConfig`.
"""
