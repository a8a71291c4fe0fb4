"""Data curation before training (paper Sec. "Data Preprocessing Pipeline" and "Dual Alignment").

`pipeline.curate` runs the stages in order; `python -m services.central_learner.curate` is its CLI.

- `digest`: what is kept of each episode after one read (frame statistics, trajectories, a few frames);
- `screen` with `visual`, `kinematics`, `crossmodal` and `reference`: the task-independent validity
  screen (which episodes go, which steps are unusable, and why), judged against the corpus's own norms;
- `metrics` and `quality`: movement-quality metrics and their group-relative score;
- `embed`: the episode video encoder trained on the corpus; `dedup`: SemDeDup and group-relative
  keep/remove within each (task, embodiment, control interface) group;
- `routing`: which alignment channel (explicit, implicit) each kept episode feeds;
- `manifest`: the dataset manifest the training stages read; `report`: Markdown + PNG summary.
"""
