"""Episode recordings: one MCAP file per episode (format in `shared.recording.schema`).

Topics (one channel per concept; views/sides that an episode lacks have no channel):

==========================  ======================  ==================================================
topic                       schema                  content (every message has ``t``, the step index)
==========================  ======================  ==================================================
/camera/{view}/rgb          tandem.Image            RGB frame, PNG (lossless)
/camera/{view}/depth        tandem.Depth            depth, uint16 mm in a 16-bit PNG
/camera/{view}/pose         tandem.Pose             camera pose in the world, 4x4 row-major
/ee/{side}/pose             tandem.Pose             end-effector / wrist pose in the world
/state                      tandem.Vector           native proprio state (NaN = not measured)
/action/native              tandem.Vector           native action issued at t
/action/camera_pose         tandem.Pose             head camera whose frame action[t]'s ee poses use
/action/canonical           tandem.CanonicalAction  absolute canonical action (130) and mask
/language                   tandem.Language         instruction, at t = 0 and whenever it changes
/subtask                    tandem.Subtask          subtask index, label, progress, done flags
/pose/confidence            tandem.Confidence       per-frame confidence of an estimated pose (human)
/extra/{group}              tandem.Extra            optional per-step fields (e.g. rl metadata)
/episode/outcome            tandem.Outcome          task score, success, moved object (once, at close)
==========================  ======================  ==================================================

Metadata records: ``tandem.episode`` (format version, status complete|incomplete, step count, declared
topics, `EpisodeMeta` as JSON) and ``tandem.ground_truth`` (generator ground truth for benchmarks).
"""

from shared.recording.dataset import SkippedFile, episode_files, iter_episodes, load_dataset
from shared.recording.reader import Episode, EpisodeReadError, read_episode
from shared.recording.schema import EpisodeMeta, Outcome
from shared.recording.writer import EpisodeWriter, Step, partial_path

__all__ = [
    "Episode",
    "EpisodeMeta",
    "EpisodeReadError",
    "EpisodeWriter",
    "Outcome",
    "SkippedFile",
    "Step",
    "episode_files",
    "iter_episodes",
    "load_dataset",
    "partial_path",
    "read_episode",
]
