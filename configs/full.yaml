# The headline recipe (docs/training.md): stages 1-3 within 60 CPU-minutes on the 2-core machine.
#   python -m services.central_learner.train data --config configs/full.yaml   # the episodes, once
#   python -m services.central_learner.train all --config configs/full.yaml
#   python -m services.central_learner.evaluate --checkpoint runs/full/stage3/policy --split all --trials 20
name: full
seed: 0
run_dir: runs/full
data:
  dirs: [data/gen/arm7, data/gen/biarm, data/gen/human]
  generate:
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 200, noise: 0.3, seed: 1, out: data/gen/arm7}
    - {source: biarm, tasks: [cube_in_bin, block_on_mat, cubes_in_bin], episodes: 60, noise: 0.3, seed: 2, out: data/gen/biarm}
    - {source: human, tasks: [cube_in_bin, block_on_mat], episodes: 80, noise: 0.3, seed: 3, out: data/gen/human}
# The object-offset head and 16 keypoint tokens, as in medium.yaml: two-task stage-3 PnP-Easy 27.5 -> 77.5.
model:
  policy: {lambda_object: 1.0, vlm: {vision: {keypoints: 16}}}
stage1:
  data: {sources: [arm7, biarm, human], channel: implicit, episodes_per_group: 25}
  frame_ae: {steps: 300, batch_size: 32, lr: 2.0e-3, warmup: 20, checkpoint_every: 100}
  lam: {steps: 600, batch_size: 32, lr: 1.0e-3, warmup: 30, checkpoint_every: 200}
  wm: {steps: 600, batch_size: 32, lr: 5.0e-4, warmup: 30, checkpoint_every: 200}
stage2:
  data: {sources: [arm7, biarm, human], channel: explicit, episodes_per_group: 40, step_stride: 3}
  optim: {steps: 600, batch_size: 32, lr: 3.0e-4, warmup: 50, checkpoint_every: 200}
  vqa_per_episode: 4
stage3:
  data: {sources: [arm7], channel: explicit, splits: [seen], step_stride: 2}
  optim: {steps: 3000, batch_size: 32, lr: 3.0e-4, warmup: 100, checkpoint_every: 250}
  vqa_per_episode: 4
evaluation: {splits: [seen, stg, ocag, big], trials: 20, chunk_steps: 8, videos: 1}
