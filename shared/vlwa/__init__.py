"""VLWA: the JoyAI-RA 0.5 model (VLM + LAC-WM + flow-matching action expert), sized for a CPU.

Modules, one concept each: `config` (frozen configs), `observation` (composite + view mask ->
tokens), `text` (tokenizer + encoder), `lam` (latent action model), `frame_ae` (future-frame latents),
`wm` (LAC-WM), `vlm` (VLM + VQA/FAST heads), `fast` (FAST tokenizer), `expert` (action expert),
`flow` (flow-matching math), `normalization`, `action_space`, `policy` (the API the services use),
`checkpoint` (safetensors + JSON manifest), `diagnostics`, `image_losses`, `layers`.
"""

from shared.vlwa.config import PolicyConfig
from shared.vlwa.policy import PolicyInfo, VLWAPolicy
from shared.vlwa.policy_io import ActRequest, ActResult, PolicyBatch, TrainSample

__all__ = ["ActRequest", "ActResult", "PolicyBatch", "PolicyConfig", "PolicyInfo", "TrainSample", "VLWAPolicy"]
