# The medium recipe: full.yaml's structure on a fifth to a quarter of its data, every network cut for the
# shared 2-core machine. fit.yaml and fit_more.yaml build on it; it stays as it is so its commands keep
# their meaning.
#   python -m services.central_learner.train data --config configs/medium.yaml   # 760 episodes
#   python benchmarks/stage1.py --config configs/medium.yaml --out runs/medium
#   python -m services.central_learner.train all --config configs/medium.yaml
#   python -m services.central_learner.evaluate --checkpoint runs/medium/stage3/policy --split seen --split stg --trials 20
name: medium
seed: 0
run_dir: runs/medium
data:
  dirs: [data/medium/arm7, data/medium/arm7_noisy, data/medium/biarm, data/medium/human]
  generate:
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 40, noise: 0.3, seed: 1, out: data/medium/arm7}
    # noisier (1.0) demonstrations show recoveries from off-path states (stage 3 only: stages 1-2 read the first 40)
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 100, noise: 1.0, seed: 11, out: data/medium/arm7_noisy}
    # 40 biarm and 40 human clips per task: with fewer the LAM generalised worse than it fit
    - {source: biarm, tasks: [cube_in_bin, block_on_mat, cubes_in_bin], episodes: 40, noise: 0.3, seed: 2, out: data/medium/biarm}
    - {source: human, tasks: [cube_in_bin, block_on_mat], episodes: 40, noise: 0.3, seed: 3, out: data/medium/human}
model:
  # the object-offset head and 16 keypoint tokens: two-task stage-3 PnP-Easy 27.5 -> 77.5
  policy: {lambda_object: 1.0, vlm: {vision: {keypoints: 16}}}
stage1:
  gap: 2  # more motion per frame pair: LAM gap 0.536 -> 0.516
  data: {sources: [arm7, biarm, human], channel: implicit, episodes_per_group: 40}
  frame_ae: {steps: 100, batch_size: 32, lr: 2.0e-3, warmup: 10, checkpoint_every: 50}
  # 6000 LAM steps meet stage 1's targets (gap 0.48 <= 0.5 over all sources; 2500 steps give 0.53)
  lam: {steps: 6000, batch_size: 32, lr: 1.0e-3, warmup: 30, checkpoint_every: 500}
  # at 600 steps the LAC-WM did not yet predict better with the latent than without; at 1500 it does
  wm: {steps: 1500, batch_size: 32, lr: 5.0e-4, warmup: 20, checkpoint_every: 250}
stage2:
  data: {sources: [arm7, biarm, human], channel: explicit, episodes_per_group: 40, step_stride: 3}
  optim: {steps: 150, batch_size: 32, lr: 3.0e-4, warmup: 15, checkpoint_every: 50}
  vqa_per_episode: 4
stage3:
  data: {sources: [arm7], channel: explicit, splits: [seen], step_stride: 2}
  # 3500 steps left the expert undertrained: 6500 lifted two seeds' PnP-Easy by 48.75 and 17.5
  optim: {steps: 6000, batch_size: 32, lr: 3.0e-4, warmup: 30, checkpoint_every: 250}
  vqa_per_episode: 4
evaluation: {splits: [seen, stg], trials: 20, chunk_steps: 8, videos: 1}
