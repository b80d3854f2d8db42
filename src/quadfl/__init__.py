"""quadfl: physics-backed validation of quadrotor trajectory-tracking controllers.

The first controller is the feedback-linearization design of "Trajectory Tracking Control of a
Quadrotor Using Feedback Linearization"; the analytic model of that paper and the MuJoCo model
``models/quadrotor.xml`` are cross-validated in the tests.
"""

__version__ = "0.1.0"
