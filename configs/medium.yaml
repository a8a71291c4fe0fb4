# The medium recipe: full.yaml's structure on a fifth to a quarter of its data (40 arm7 demos per task
# instead of 200, 15 biarm, 20 human), the LAM at full's 600 steps, every other network cut to fit the
# shared 2-core machine as it was on 2026-12-13 (load average 5-7, an un-niced training run and tests
# beside it): stages 1-3 in about 50 minutes of wall time, evaluation (seen + stg) on top.
#   python -m services.central_learner.train data --config configs/medium.yaml   # ~2.5 min, 245 episodes
#   python benchmarks/stage1.py --config configs/medium.yaml --out runs/medium
#   python -m services.central_learner.train all --config configs/medium.yaml
#   python -m services.central_learner.evaluate --checkpoint runs/medium/stage3/policy --split seen --split stg \
#       --tasks cube_in_bin block_on_mat --trials 20
# Measured wall time per step (nice -n 10, 1 torch thread, batch 32, 8-step timing run, load 5-7):
#   frame AE 0.60 s, LAM 0.23 s, LAC-WM 0.45 s, stage 2 0.48 s, stage 3 0.60 s; fixed costs: stage 1
#   clips + tokenizer + diagnostics ~60 s, stage 2 samples ~30 s, stage 3 samples ~65 s. Minutes later
#   the frame AE ran at 3.2 s/step (the niced process got ~30% of a core): plan with 4x the timing run.
# Arithmetic at 4x: stage 1 = 4 * (100*0.60 + 600*0.23 + 300*0.45 + 60) = 1570 s (~26 min);
#   stage 2 = 4 * (150*0.48 + 30) = 410 s (~7 min); stage 3 = 4 * (400*0.60 + 65) = 1220 s (~20 min);
#   ~53 min in all; full.yaml's 300/600/600/600/3000 steps would take ~3 h at the same rate.
# 2026-12-13, later: LAM 600 -> 2500 steps and LAC-WM 300 -> 1500 (the warping LAM decoder keeps improving past
#   600 steps, later still on the mixed corpus, whose latents start to matter only after ~500 steps); stage 3
#   400 -> 1500 steps (with the noise-heavy flow-time schedule the policy keeps learning: 1500 steps of stage 3
#   alone scored 17.5 / 47.5 on cube_in_bin / block_on_mat).
# 2026-12-13, third pass (docs/results/training_medium_v3.md): biarm 15 -> 40 and human 20 -> 40 episodes per
#   task, stage 1 reading 40 per group, frame gap 2, LAM 6000 steps: stage 1 in 1523 CPU-s, all three
#   stage-1 targets met (LAM gap 0.48 over all sources). Stages 2-3 not rerun on the larger corpus yet.
# Measured (docs/results/training_medium.md): stage 1 997 s wall / 392 CPU-s (load 10-12 falling to 3);
#   stage 2 91 s and stage 3 162 s once the load fell to 1-3; evaluation 58 s for 80 trials.
# 2026-12-14 (docs/results/training_probes_v5.md): 100 noisier (1.0) arm7 demonstrations per task, the
#   object-offset head and 16 keypoint tokens, stage 3 3500 steps. Stages 1-3 in ~48 CPU-minutes: seen
#   PnP-Easy 26.25, seen average 16.8; the same stage 3 alone (model.wm=null, stage2=null) 58.75 / 36.7.
# 2026-12-14, evening (docs/results/training_probes_v9.md): stage 3 3500 -> 6000 steps. Stage 3 alone at 6500 steps
#   scored seen PnP-Easy 62.5 / 55.0 on training seeds 1 / 2 against 13.75 / 37.5 at 3500 (seen average 38.8 / 39.5
#   against 10.5 / 23.5); the ablation figures of training_probes_v6-v8 are for 3500 steps.
# 2026-12-15 (docs/results/training_probes_v11.md): stage 1 stays at LAM 6000 steps, the setting that meets
#   the stage-1 issue's targets (benchmarks/stage1.py above). `--set stage1.lam.steps=2500 --set
#   stage3.optim.steps=8000` fits stages 1-3 in 55.5 / 55.7 CPU-minutes (seeds 0 / 1: PnP-Easy 66.25 / 66.25, seen
#   average 44.5 / 40.0; the default recipe: 70.0 / 28.75 and 41.15 / 18.85 in 63.1 / 72.5).
# 2026-12-15, later (docs/results/training_probes_v12.md): that variant's stage 1 measured with benchmarks/stage1.py:
#   LAM gap 0.53 over all sources (target <= 0.5; arm7 0.50), probe R^2 0.73, LAC-WM lower with the latent, so LAM 6000
#   stays the default and the within-budget variant stays an override.
# 2026-12-23 (docs/results/training_probes_v14.md): modality dropout on D_t. The within-budget overrides plus
#   `--set model.policy.expert.wm_norm=true --set model.policy.expert.wm_drop=0.5 --set stage3.fast_fraction=0.25`
#   (stages 2 and 3 both need the model flags): seed 0, seen PnP-Easy 80.0 / seen average 50.8 at 8000 stage-3
#   steps in 64.5 CPU-minutes (59.0 with stage 1's less loaded v13 figure); 88.75 / 53.2 at 10000 steps.
name: medium
seed: 0
run_dir: runs/medium
data:
  dirs: [data/medium/arm7, data/medium/arm7_noisy, data/medium/biarm, data/medium/human]
  generate:
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 40, noise: 0.3, seed: 1, out: data/medium/arm7}
    - {source: arm7, tasks: [cube_in_bin, block_on_mat, peg_in_hole, drawer_stow], episodes: 100, noise: 1.0, seed: 11, out: data/medium/arm7_noisy}
    - {source: biarm, tasks: [cube_in_bin, block_on_mat, cubes_in_bin], episodes: 40, noise: 0.3, seed: 2, out: data/medium/biarm}
    - {source: human, tasks: [cube_in_bin, block_on_mat], episodes: 40, noise: 0.3, seed: 3, out: data/medium/human}
model:
  policy: {lambda_object: 1.0, vlm: {vision: {keypoints: 16}}}
stage1:
  gap: 2
  data: {sources: [arm7, biarm, human], channel: implicit, episodes_per_group: 40}
  frame_ae: {steps: 100, batch_size: 32, lr: 2.0e-3, warmup: 10, checkpoint_every: 50}
  lam: {steps: 6000, batch_size: 32, lr: 1.0e-3, warmup: 30, checkpoint_every: 500}
  wm: {steps: 1500, batch_size: 32, lr: 5.0e-4, warmup: 20, checkpoint_every: 250}
stage2:
  data: {sources: [arm7, biarm, human], channel: explicit, episodes_per_group: 40, step_stride: 3}
  optim: {steps: 150, batch_size: 32, lr: 3.0e-4, warmup: 15, checkpoint_every: 50}
  vqa_per_episode: 4
stage3:
  data: {sources: [arm7], channel: explicit, splits: [seen], step_stride: 2}
  optim: {steps: 6000, batch_size: 32, lr: 3.0e-4, warmup: 30, checkpoint_every: 250}
  vqa_per_episode: 4
evaluation: {splits: [seen, stg], trials: 20, chunk_steps: 8, videos: 1}
