"""The human egocentric data source: a floating hand seen from a moving head camera.

Importing this package registers the ``human`` embodiment with the sim_env robot layer and makes the
PnP-Easy tasks available to it (`HUMAN_TASKS`), so `services.sim_env.make_env("human", task)` and the
gymnasium ids ``tandem/human-<task>-v0`` exist, with the tasks' scripted experts driving the hand.
See `services.sim_env.human.robot` for the hand, the attachment grasp and the two states (true and
estimated), and `services.sim_env.generate` for how a human clip is recorded.
"""

from services.sim_env.human.estimator import EstimatorConfig, PoseEstimator, PoseQuality, active_config, configure
from services.sim_env.human.robot import BoundHuman, HumanRobot
from services.sim_env.robots import ROBOTS, register_robot
from services.sim_env.tasks import add_embodiment

HUMAN_TASKS = ("cube_in_bin", "block_on_mat")
"""Tasks the scripted hand performs (the arm7 PnP-Easy ones)."""

if "human" not in ROBOTS:
    register_robot(HumanRobot())
for _task in HUMAN_TASKS:
    add_embodiment(_task, "human")

__all__ = [
    "HUMAN_TASKS",
    "BoundHuman",
    "EstimatorConfig",
    "HumanRobot",
    "PoseEstimator",
    "PoseQuality",
    "active_config",
    "configure",
]
