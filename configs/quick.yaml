# The quick profile (`make up` trains it when no checkpoint exists): stages 1-3 in minutes. It runs
# the whole pipeline on a small dataset; the policy it gives is a starter, far below configs/full.yaml.
#   python -m services.central_learner.train data --config configs/quick.yaml
#   python -m services.central_learner.train all --config configs/quick.yaml
name: quick
seed: 0
run_dir: runs/quick
data:
  dirs: [data/quick]
  generate:
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 12, noise: 0.3, seed: 1, out: data/quick/arm7}
    - {source: biarm, tasks: [cube_in_bin], episodes: 4, noise: 0.3, seed: 2, out: data/quick/biarm}
    - {source: human, tasks: [cube_in_bin], episodes: 6, noise: 0.3, seed: 3, out: data/quick/human}
stage1:
  data: {sources: [arm7, biarm, human], channel: implicit, episodes_per_group: 6}
  frame_ae: {steps: 60, batch_size: 16, lr: 2.0e-3, warmup: 5, checkpoint_every: 30}
  lam: {steps: 60, batch_size: 16, lr: 1.0e-3, warmup: 5, checkpoint_every: 30}
  wm: {steps: 60, batch_size: 16, lr: 5.0e-4, warmup: 5, checkpoint_every: 30}
  diagnostics_batch: 64
stage2:
  data: {sources: [arm7, biarm, human], channel: explicit, episodes_per_group: 6, step_stride: 3}
  optim: {steps: 60, batch_size: 16, lr: 3.0e-4, warmup: 5, checkpoint_every: 30}
  vqa_per_episode: 2
stage3:
  data: {sources: [arm7], channel: explicit, splits: [seen], step_stride: 2}
  optim: {steps: 200, batch_size: 16, lr: 3.0e-4, warmup: 10, checkpoint_every: 50}
  vqa_per_episode: 2
evaluation: {splits: [seen], trials: 2, chunk_steps: 8, videos: 1}
