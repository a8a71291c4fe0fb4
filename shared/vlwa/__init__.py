"""VLWA: the JoyAI-RA 0.5 model (VLM + LAC-WM + flow-matching action expert), sized for a CPU.

Modules, one concept each: `config` (frozen configs), `observation` (composite + view mask ->
tokens), `text` (tokenizer + encoder), `lam` (latent action model), `frame_ae` (future-frame latents),
`wm` (LAC-WM), `vlm` (VLM + VQA/FAST heads), `fast` (FAST tokenizer), `expert` (action expert),
`flow` (flow-matching math), `normalization`, `action_space`, `policy` (`VLWAPolicy`, the API the services
use, delegating to:) `networks` (its networks), `inputs` (raw inputs -> normalised tensors), `inference`
(chunks, embeddings, VQA answers), `losses` (the stage-2/3 objective), `checkpoint` (safetensors + JSON
manifest, for the policy and the stage-1 components); `policy_io` (its request, result, sample, batch and
info types), `diagnostics`, `image_losses`, `layers`.
"""

from shared.vlwa.config import PolicyConfig
from shared.vlwa.policy import VLWAPolicy
from shared.vlwa.policy_io import ActResult, PolicyBatch, PolicyInfo, PolicyRequest, TrainSample

__all__ = ["ActResult", "PolicyBatch", "PolicyConfig", "PolicyInfo", "PolicyRequest", "TrainSample", "VLWAPolicy"]
