"""The closed-loop benchmark harness (`python -m services.central_learner.evaluate`).

Modules: `scoring` (pure score aggregation), `trials` (controllers and one trial), `harness` (every
trial of a benchmark, written out), `figures` (the main-results bar chart), `video` (GIFs), `outer`
(the outer loop's `evaluate(policy_dir, seeds)`).
"""
