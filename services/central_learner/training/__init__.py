"""Training stages 1-3 of the VLWA (`python -m services.central_learner.train`), see docs/training.md.

Modules: `recipe` (YAML recipes), `episodes` (which episodes and steps), `samples` and `vqa` (sample
builders), `policy_data` (tokenizers, statistics, batches), `loop` (resumable optimisation),
`curves` (loss PNGs), `stage1` (frame AE, LAM, labelling, LAC-WM), `policy_stage` (stages 2-3),
`finetune` (the outer loop's fine-tuning).
"""
