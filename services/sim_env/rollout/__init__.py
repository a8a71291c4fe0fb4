"""Rollout workers: N MuJoCo envs per process running the inner loop's data side.

- `worker`: the process (Zenoh session, presence, heartbeats, operator control, crash recovery)
- `slot`: one env on its own thread (episodes of decisions; who may move the robot)
- `execute`: one decision (policy chunk prefix, simulated operator, or operator correction), recorded
- `transitions`: the `Transition`s streamed to the edge; `reward`; `stages` (task phases)
- `control`: operator commands; `operator`: the simulated operator; `policy`: POST /act with retries
- `link`: the Zenoh outbox; `recorder`: MCAP recording and recovery of killed episodes
"""
