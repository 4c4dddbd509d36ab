"""UDE sliding-mode control of the Quanser rotary flexible joint, for ROS 2 Jazzy.

The map -- each folder, what it does, what it may import (test_architecture.py
checks it):

``core/``        the maths, numpy/scipy only: the Quanser model and its phase
                 variables (``model``), the UDE sliding-mode law with its
                 voltage limit and anti-wind-up (``controller``), the exact plant
                 step (``plant``), the velocity filter (``filters``), the command
                 u_m(t) (``command``), the paper's continuous-time loop, exact
                 and integrated (``continuous``), the sampled loop of the nodes
                 (``sampled``; one run in plain floats: ``scalar``), expm on one
                 BLAS thread (``linalg``). Imports nothing of ROS or matplotlib.
``parameters/``  the nodes' ROS parameters declared once (``schema``), one
                 validator per node (``configs``), params files matched to nodes
                 as rcl matches them (``files``). Imports the core.
``runtime/``     the plant's and the controller's loops with time and messages
                 as plain values: deadlines, watchdog, time base, catch-up,
                 accounting, lockstep pacing; each node's status level and line
                 (``status``); the machine's own wake-up floor (``floor``); who
                 sends on a topic, judged by what arrives (``senders``).
                 Imports the core; never rclpy.
``io/``          bags: rosbag2 with MCAP storage through rosbags, recovery; the
                 loop's messages as CDR bytes, a batch of rows as JointStates
                 (``cdr``); the key-values of a diagnostic status (``diagnostics``).
``nodes/``       the rclpy shells (``plant_node``, ``controller_node``,
                 ``recorder_node``; ``loop_node``: the plant and the controller
                 composed in one process; ``bench_node``: with the recorder
                 too): parameters, publishers, subscriptions, the
                 executor, calls into their runtime; ``/diagnostics``
                 (``diagnostics``). Import the layers above.
``app/``         the ``flexjoint`` command line: ``run`` (a supervisor of named
                 steps: ``runplan`` plans, pure; ``supervise`` holds the processes
                 and the run's monitor node), ``paper``, ``sweep``, ``plot``,
                 ``recover``, reports, figures, one policy for output directories
                 (``outdir``). Imports core, parameters, runtime and io; starts
                 the nodes, never imports them.

``launch/flexjoint.launch.py`` (beside the package) starts the nodes with ros2/launch.

``errors.py`` holds every exception the package raises.
"""

from __future__ import annotations

__version__ = "0.1.0"
