"""shoal over ROS 1: the onboard controller as a node, the simulator as a world (SITL).

* :mod:`shoal.ros.wire`: how the boundary types (:mod:`shoal.boundary`) travel as standard
  ROS 1 messages, both ways, and what makes a received message malformed;
* :mod:`shoal.ros.node`: one UAV's :class:`~shoal.onboard.controller.SwarmController` as a ROS node
  (``shoal ros node``), onboard-side glue: it imports nothing of the world;
* :mod:`shoal.ros.world`: the simulator as a ROS world (``shoal ros world``), lock-step on
  simulated time, and ``shoal ros launch`` (roscore, the world and one node per UAV).

Nothing here imports ``rospy`` at import time: ``import shoal`` never needs ROS. The topics,
types, frames and parameters are described in ``docs/ros.md``.
"""
