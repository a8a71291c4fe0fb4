"""The inference service: VLWA action chunks on POST /act, batched, with hot-swapped versioned weights.

Modules in the order a request meets them: `app` (FastAPI app, lifespan), `api` (routes), `wire` (bodies
in JSON or msgpack), `inputs` (decoding and checks against what is served), `batcher` (dynamic batching),
`serving` (the model slot and one batch), `frames` (world-frame targets). Around them: `runtime` (what a
running service holds), `weights` (announced versions and adapters into the slot), `presence`
(liveliness and heartbeats), `metrics`, `errors`, `settings`.
"""
