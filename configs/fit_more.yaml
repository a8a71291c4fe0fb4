# The training recipe: fit.yaml with a second 100 noisy arm7 demonstrations per seen task for stage 3 and
# 16000 stage-3 steps instead of 8000. It fits 60 CPU-minutes (57-59.4 measured) only on a Zen 5 / AVX-512
# host (a stage-3 step ~0.16 CPU-s); on AVX2 hosts a step costs about twice that, and fit.yaml fits there.
# The extra directory sorts after data/medium/arm7, so stages 1-2 (40 episodes per source and task,
# sorted by path) read the same episodes as fit.yaml; only stage 3 sees the extra ones.
#   python -m services.central_learner.train data --config configs/fit_more.yaml   # 1160 episodes
#   python -m services.central_learner.train all --config configs/fit_more.yaml
#   python -m services.central_learner.evaluate --checkpoint runs/fit_more/stage3/policy --split seen --trials 50
#   python -m services.central_learner.ablations --config configs/fit_more.yaml --splits seen stg ocag big   # the ablation table
base: fit.yaml
name: fit_more
run_dir: runs/fit_more
data:
  dirs: [data/medium/arm7, data/medium/arm7_noisy, data/medium/arm7_noisy2, data/medium/biarm, data/medium/human]
  generate:
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 40, noise: 0.3, seed: 1, out: data/medium/arm7}
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 100, noise: 1.0, seed: 11, out: data/medium/arm7_noisy}
    # stage 3 was short of data: at 16000 steps these lift PnP-Easy 71.5 -> 87.0, seen average 59.5 -> 73.3
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 100, noise: 1.0, seed: 12, out: data/medium/arm7_noisy2}
    - {source: biarm, tasks: [cube_in_bin, block_on_mat, cubes_in_bin], episodes: 40, noise: 0.3, seed: 2, out: data/medium/biarm}
    - {source: human, tasks: [cube_in_bin, block_on_mat], episodes: 40, noise: 0.3, seed: 3, out: data/medium/human}
stage3:
  optim: {steps: 16000}  # the hard tasks' middle subtasks were still climbing at 14000
