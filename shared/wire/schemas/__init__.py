"""Wire schemas: one pydantic model per message, used on HTTP, Zenoh and Redis alike."""

from shared.wire.schemas.act import ACT_REQUEST, ActRequest, ActRequestBase, ActResponse, ImageData, Timing, act_request
from shared.wire.schemas.arrays import NDArray
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.manifest import DataSummary, WeightAnnouncement, WeightManifest
from shared.wire.schemas.operator import (
    Correction,
    EmergencyStop,
    Label,
    OperatorCommand,
    Pause,
    Release,
    Resume,
    Takeover,
)
from shared.wire.schemas.transition import EpisodeSummary, ObsRef, Transition

__all__ = [
    "ACT_REQUEST",
    "ActRequest",
    "ActRequestBase",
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
    "act_request",
]
