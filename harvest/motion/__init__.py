"""The motion stage: bunch skeletons + joint state -> a validated, jerk-limited trajectory.

Entry point :func:`harvest.motion.motion.plan_motion`. Modules, in the order the stage runs them:
:mod:`~harvest.motion.robot` (robot YAML -> Pinocchio models, with its config in
:mod:`~harvest.motion.robot_config`), :mod:`~harvest.motion.collision` (scene primitives ->
collision scene, built from :mod:`~harvest.motion.collision_shapes`), :mod:`~harvest.motion.cut_pose`
(cut poses), :mod:`~harvest.motion.ik`, :mod:`~harvest.motion.planning` (OMPL),
:mod:`~harvest.motion.timing` (Ruckig) and :mod:`~harvest.motion.verify` (dense validation).
:mod:`~harvest.motion.motion_config` holds the stage's config and
:mod:`~harvest.motion.motion_scenes` synthetic test scenes.
"""
