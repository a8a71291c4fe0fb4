# Issue 6's within-budget recipe for AVX2 hosts: medium.yaml (data, networks) with the settings that fit
# stages 1-3 in about 60 CPU-minutes there (seed 0: seen PnP-Easy 80.0, seen average 50.8). On a Zen 5 /
# AVX-512 host, where a step costs half as much, fit_more.yaml also fits and scores higher.
#   python -m services.central_learner.train data --config configs/fit.yaml     # ~6 min, 760 episodes
#   python -m services.central_learner.train all --config configs/fit.yaml
#   python -m services.central_learner.evaluate --checkpoint runs/fit/stage3/policy --split seen --split stg --trials 20
#   python -m services.central_learner.ablations --config configs/fit.yaml --out runs/ablations_fit
base: medium.yaml
name: fit
run_dir: runs/fit
model:
  # modality dropout + LayerNorm on D_t, so the expert also acts from U_t alone: PnP-Easy 67.5 -> 88.75 (one seed)
  policy: {expert: {wm_norm: true, wm_drop: 0.5}}
stage1:
  lam: {steps: 2500}  # a shorter LAM (gap 0.53 against 6000 steps' 0.48) that serves stages 2-3 as well
stage3:
  optim: {steps: 8000}  # what fits the budget beside stage 1 on an AVX2 host
  fast_fraction: 0.25  # the FAST head on every sample costs about a quarter of a step
