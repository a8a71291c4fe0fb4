"""The human egocentric data source: a floating hand seen from a moving head camera.

Importing this package registers the ``human`` embodiment with the sim_env robot layer and makes the
PnP-Easy tasks and the drawer task available to it (`HUMAN_TASKS`), so `shared.sim.make_env("human", task)` and the
gymnasium ids ``tandem/human-<task>-v0`` exist, with the tasks' scripted experts driving the hand.
See `shared.sim.human.robot` for the hand, the attachment grasp and the two states (true and
estimated), and `shared.sim.generate` for how a human clip is recorded.
"""

from shared.sim.human.estimator import EstimatorConfig, PoseEstimator, PoseQuality, active_config, configure
from shared.sim.human.robot import BoundHuman, HumanRobot
from shared.sim.robots import ROBOTS, register_robot
from shared.sim.tasks import add_embodiment

HUMAN_TASKS = ("cube_in_bin", "block_on_mat", "drawer_stow")
"""Tasks the scripted hand performs (10 of 10 scripted clips succeed on seen and on broad). Not
peg_in_hole: the attachment grasp carries the peg rigidly and 0 of 6 clips got it into the hole."""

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
