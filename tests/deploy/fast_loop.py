"""Settings that make the whole loop quick enough for an end-to-end test (`make up` or compose)."""

import json

# Fast settings for the test, through the same TANDEM_* variables a user would set: an outer-loop round
# only when asked (and published whatever it scores), a short fine-tune, one short evaluation trial, an
# edge that publishes its residual after few updates.
FAST_ENV = {
    "TANDEM_CENTRAL_OUTER_LOOP": json.dumps(
        {"every_successes": 100_000, "every_minutes": None, "margin": 1.0, "check_interval_s": 0.5}
    ),
    "TANDEM_CENTRAL_FINETUNE": json.dumps({"samples": 32, "steps": 4, "batch_size": 8}),
    "TANDEM_CENTRAL_EVALUATION": json.dumps({"seeds": [100_000], "max_steps": 40}),
    "TANDEM_EDGE_PUBLISH_EVERY": "20",
    "TANDEM_EDGE_TD3": json.dumps({"warmup_updates": 50}),
}
