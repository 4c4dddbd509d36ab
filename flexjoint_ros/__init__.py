"""UDE sliding-mode control of the Quanser rotary flexible joint, for ROS 2.

The numeric core (``model``, ``controller``, ``plant``, ``filters``,
``simulation``) imports nothing from ROS; the nodes live in ``flexjoint_ros.nodes``.
"""

from __future__ import annotations

__version__ = "0.1.0"
