# Issue 36's recipe: fit.yaml's budget with a broad human and cross-embodiment pretraining corpus, as the
# paper's design has it. arm7 post-training data stays on split seen; the human (ego) clips and the biarm
# episodes are drawn on split broad (anywhere in the workspace, either relation, seen or unseen objects
# and scenes, none of shared.sim.variation.HELD_OUT), for three human tasks (drawer_stow too). Stages 1-2
# read them; stage 2 gets the policy steps that fit.yaml gave stage 3 beyond 5500, so the VLM and the
# expert learn from the corpus before stage 3 adapts them to the target robot. Photometric jitter in
# stages 2-3 (brightness, contrast, colour gains).
#   python -m services.central_learner.train data --config configs/broad.yaml
#   python -m services.central_learner.train all --config configs/broad.yaml
#   python -m services.central_learner.evaluate --checkpoint runs/broad/stage3/policy --split all --trials 20
#   python -m services.central_learner.scaling --config configs/broad.yaml --validation data/broad/human_val
base: fit.yaml
name: broad
run_dir: runs/broad
data:
  dirs: [data/medium/arm7, data/medium/arm7_noisy, data/broad/biarm, data/broad/human]
  generate:
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 40, noise: 0.3, seed: 1, out: data/medium/arm7}
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 100, noise: 1.0, seed: 11, out: data/medium/arm7_noisy}
    - {source: biarm, tasks: [cube_in_bin, block_on_mat, cubes_in_bin], episodes: 40, split: broad, noise: 0.3, seed: 22, out: data/broad/biarm}
    - {source: human, tasks: [cube_in_bin, block_on_mat, drawer_stow], episodes: 80, split: broad, noise: 0.3, seed: 23, out: data/broad/human}
    # held-out human clips (not in data.dirs): the scaling study's stage-2 validation set and coverage probe
    - {source: human, tasks: [cube_in_bin, block_on_mat, drawer_stow], episodes: 16, split: broad, noise: 0.3, seed: 24, out: data/broad/human_val}
stage1:
  data: {sources: [arm7, biarm, human], channel: implicit, splits: [seen, broad], episodes_per_group: 80}
stage2:
  data: {sources: [arm7, biarm, human], channel: explicit, splits: [seen, broad], episodes_per_group: 80, step_stride: 3}
  optim: {steps: 2500, batch_size: 32, lr: 3.0e-4, warmup: 30, checkpoint_every: 250}
  photometric: {brightness: 0.5, contrast: 0.3, color: 0.25}
stage3:
  optim: {steps: 5500}
  photometric: {brightness: 0.5, contrast: 0.3, color: 0.25}
evaluation: {splits: [seen, stg, ocag, big], trials: 20, chunk_steps: 8, videos: 1}
