# Issue 6's within-budget recipe: medium.yaml (data, networks) with the settings measured to fit stages 1-3
# in about 60 CPU-minutes on v14's host (docs/results/training_probes_v14.md, seed 0: seen PnP-Easy 80.0, seen
# average 50.8; v15 reproduced those scores exactly, and measured 82.6 CPU-minutes on a slower, loaded host):
# a shorter LAM (2500 steps instead of 6000, which still serves stage 2-3), 8000 stage-3 steps, modality
# dropout and a LayerNorm on the world model's tokens D_t, and the FAST head on a quarter of stage 3's samples
# (it costs a quarter of each step). medium.yaml stays as it was so its measured commands keep their meaning.
# On a Zen 5 / AVX-512 host (v17-v18), where a step costs half as much, configs/fit_more.yaml (more stage-3
# demonstrations and steps) also fits the budget and scores higher (docs/results/training_probes_v18.md).
#   python -m services.central_learner.train data --config configs/fit.yaml     # ~6 min, 760 episodes
#   python -m services.central_learner.train all --config configs/fit.yaml
#   python -m services.central_learner.evaluate --checkpoint runs/fit/stage3/policy --split seen --split stg --trials 20
#   python -m services.central_learner.ablations --config configs/fit.yaml --out runs/ablations_fit
base: medium.yaml
name: fit
run_dir: runs/fit
model:
  policy: {expert: {wm_norm: true, wm_drop: 0.5}}
stage1:
  lam: {steps: 2500}
stage3:
  optim: {steps: 8000}
  fast_fraction: 0.25
