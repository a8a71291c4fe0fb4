"""Data curation before training (paper Sec. "Data Preprocessing Pipeline" and "Dual Alignment").

Stages, one module each: `metrics` (movement quality), `screen` (task-independent validity screen),
`embed` (episode video encoder), `dedup` (SemDeDup and group-relative selection), `routing` (which
alignment channel each episode feeds), `manifest` (the dataset manifest training stages read) and
`report` (Markdown + PNG summary).
"""
