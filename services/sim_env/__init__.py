"""The sim_env service: rollout workers that run MuJoCo envs (`shared.sim`) against POST /act."""
