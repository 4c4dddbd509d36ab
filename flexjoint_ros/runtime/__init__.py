"""The loops of the plant and the controller, without ROS.

Time and messages come in as plain values (seconds, nanosecond stamps, lists
of floats), what to publish comes out; the nodes in :mod:`flexjoint_ros.nodes`
only move these to and from topics. Imports the core, never rclpy.
"""

from flexjoint_ros.runtime.controller import ControllerRuntime, ControlOutput
from flexjoint_ros.runtime.plant import PlantRuntime, PlantSample

__all__ = ["ControlOutput", "ControllerRuntime", "PlantRuntime", "PlantSample"]
