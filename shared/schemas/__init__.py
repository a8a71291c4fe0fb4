"""Wire schemas: one pydantic model per message, used on HTTP, Zenoh and Redis alike."""

from shared.schemas.act import ActRequest, ActResponse, ImageData, Timing
from shared.schemas.arrays import NDArray
from shared.schemas.heartbeat import Heartbeat
from shared.schemas.manifest import DataSummary, WeightAnnouncement, WeightManifest
from shared.schemas.operator import (
    Correction,
    EmergencyStop,
    Label,
    OperatorCommand,
    Pause,
    Release,
    Resume,
    Takeover,
)
from shared.schemas.transition import EpisodeSummary, ObsRef, Transition

__all__ = [
    "ActRequest",
    "ActResponse",
    "Correction",
    "DataSummary",
    "EmergencyStop",
    "EpisodeSummary",
    "Heartbeat",
    "ImageData",
    "Label",
    "NDArray",
    "ObsRef",
    "OperatorCommand",
    "Pause",
    "Release",
    "Resume",
    "Takeover",
    "Timing",
    "Transition",
    "WeightAnnouncement",
    "WeightManifest",
]
