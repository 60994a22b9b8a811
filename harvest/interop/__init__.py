"""Real cameras and controllers: recordings and live RealSense frames in, standard trajectories out.

- :func:`~harvest.interop.recording.import_recording`: RealSense ``.bag``/``.db3`` or ROS 1/2 bag
  -> frame folders (depth aligned to colour).
- :func:`~harvest.interop.capture.capture`: frames from a connected RealSense (``[realsense]`` extra).
- :func:`~harvest.interop.export.export_plan`: plan.json -> ``trajectory_msgs/JointTrajectory``
  -shaped dict or CSV; :func:`~harvest.interop.export.cut_pose_stamped` gives the cut pose.
"""

from harvest.interop.capture import capture
from harvest.interop.export import cut_pose_stamped, export_plan
from harvest.interop.recording import ImportResult, import_recording

__all__ = ["ImportResult", "capture", "cut_pose_stamped", "export_plan", "import_recording"]
