"""Fixtures of the edge actor tests."""

from __future__ import annotations

import torch

# The networks are small: several torch threads on a shared machine only contend (10x slower here).
torch.set_num_threads(1)
