"""A validated wire `ActRequest` -> a `Job` for the policy: images decoded, the rest checked against what is served.

The schema (`shared.wire.schemas.act`) already checks embodiment, state length and views; what needs the
served model (image size, which adapters exist and fit) or real decoding is checked here, and every
refusal is a 4xx naming the field.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from services.inference.errors import ActError
from services.inference.frames import rigid_transform_error
from services.inference.serving import Adapter, Job, Served, adapter_mismatch
from shared.vlwa import PolicyRequest
from shared.wire.images import ImageDecodeError, decode_image
from shared.wire.schemas.act import ActRequestBase


def needs_decoding(request: ActRequestBase) -> bool:
    """True when an image is compressed (worth a thread); raw pixels are a copy."""
    return any(img.format != "raw" for img in request.images.values())


def decode_views(request: ActRequestBase, size: int, max_pixels: int) -> dict[str, NDArray[np.uint8]]:
    views = {}
    for name, payload in request.images.items():
        try:
            views[name] = decode_image(payload, expected=(size, size), max_pixels=max_pixels)
        except ImageDecodeError as exc:
            raise ActError(422, "bad_image", f"images.{name}: {exc}", field=f"images.{name}") from None
    return views


def make_job(
    request: ActRequestBase, views: dict[str, NDArray[np.uint8]], served: Served, adapters: Mapping[str, Adapter]
) -> Job:
    camera_world = None
    if request.camera_world is not None:
        camera_world = np.asarray(request.camera_world, dtype=np.float64)
        problem = rigid_transform_error(camera_world)
        if problem is not None:
            raise ActError(422, "invalid_request", f"camera_world: {problem}", field="camera_world")
    name = request.residual_adapter
    if name is not None:
        adapter = adapters.get(name)
        if adapter is None:
            raise ActError(
                422, "unknown_adapter", f"residual_adapter: no adapter {name!r}; known: {sorted(adapters)}",
                field="residual_adapter",
            )  # fmt: skip
        problem = adapter_mismatch(adapter, served)
        if problem is not None:
            raise ActError(409, "adapter_mismatch", f"residual_adapter: {name!r}: {problem}", field="residual_adapter")
    prefix, delay = None, 0
    if request.rtc is not None:
        prefix, delay = rtc_prefix(request, served)
    state = np.asarray(request.state, dtype=np.float64)
    return Job(
        PolicyRequest(views, request.instruction, state, request.embodiment, prefix=prefix, delay=delay),
        mode=request.mode,
        seed=request.seed,
        noise_scale=request.noise_scale,
        adapter=name,
        camera_world=camera_world,
    )


def rtc_prefix(request: ActRequestBase, served: Served) -> tuple[NDArray[np.float64], int]:
    """The real-time-chunking prefix as the policy takes it; 4xx when it cannot belong to the served chunk."""
    rtc = request.rtc
    assert rtc is not None
    if rtc.model_version != served.version:
        raise ActError(
            409, "prefix_version",
            f"rtc.model_version: the prefix comes from v{rtc.model_version}, v{served.version} is served "
            "(send this request without rtc, then chunk on from its answer)",
            field="rtc.model_version",
        )  # fmt: skip
    horizon = served.policy.config.expert.horizon
    if len(rtc.actions) > horizon:
        raise ActError(
            422, "invalid_request", f"rtc.actions: {len(rtc.actions)} actions, the served chunk has {horizon}",
            field="rtc.actions",
        )  # fmt: skip
    return np.asarray(rtc.actions, dtype=np.float64), rtc.delay
