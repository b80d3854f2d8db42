"""quadfl: physics-backed validation of quadrotor trajectory-tracking controllers.

The first controller is the feedback-linearization design of "Trajectory Tracking Control of a
Quadrotor Using Feedback Linearization"; the analytic model of that paper and the MuJoCo model
``models/quadrotor.xml`` are cross-validated in the tests.
"""

import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")  # off-screen rendering without a display; before any mujoco import

__version__ = "0.1.0"
