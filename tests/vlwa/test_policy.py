"""VLWAPolicy: act over the embodiment registry, act vs act_batch, save/load, training batches, ablations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from shared.core.canonical import slot as slot_slice
from shared.core.chunks import canonicalize_chunk
from shared.core.embodiments import EMBODIMENTS, get_embodiment
from shared.core.geometry import matrix_to_pose6, pose6_to_matrix
from shared.core.views import composite
from shared.vlwa import PolicyConfig, PolicyInfo, PolicyRequest, TrainSample, VLWAPolicy
from shared.vlwa.config import WMConfig
from shared.vlwa.fast import FASTTokenizer
from shared.vlwa.normalization import Normalizer, QuantileStats
from shared.vlwa.wm import LACWM
from shared.weights.artifacts import bundle, read_bundle

INSTRUCTION = "pick up the red cube and place it in the bin"


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _requests(rng, random_views, random_state) -> list[PolicyRequest]:
    return [
        PolicyRequest(random_views(rng, get_embodiment(name).views), INSTRUCTION, random_state(rng, name), name)
        for name in ("arm7", "human", "biarm", "arm7")
    ]


@pytest.mark.parametrize("name", sorted(EMBODIMENTS))
def test_act_for_every_embodiment(policy, random_views, random_state, rng, name: str) -> None:
    emb = get_embodiment(name)
    r = policy.act(random_views(rng, emb.views), INSTRUCTION, random_state(rng, name), name, generator=_gen())
    assert r.native.shape == (16, emb.native_dim) and np.isfinite(r.native).all()
    assert r.canonical.shape == (16, 130) and (r.canonical[:, emb.mask == 0] == 0).all()
    assert r.embedding.shape == (128,) and r.version == "random-init"
    # ee targets come back in the conditioning camera frame: the canonical (chunk-relative) pose
    # composed with the state's ee pose.
    state = random_state(rng, name)
    r = policy.act(random_views(rng, emb.views), INSTRUCTION, state, name, generator=_gen())
    for slot in emb.pose_slots():
        sl = emb.native_slices[slot]
        rel = r.canonical[:, slot_slice(slot)]
        expected = matrix_to_pose6(pose6_to_matrix(state[sl]) @ pose6_to_matrix(rel.astype(np.float64)))
        assert np.allclose(r.native[:, sl][:, :3], expected[:, :3], atol=1e-5)


def test_act_and_act_batch_agree(policy, random_views, random_state, rng) -> None:
    requests = _requests(rng, random_views, random_state)
    g = _gen(5)
    single = [policy.act(r.views, r.instruction, r.state, r.embodiment, generator=g) for r in requests]
    batch = policy.act_batch(requests, generator=_gen(5))
    for a, b in zip(single, batch, strict=True):
        assert np.allclose(a.native, b.native, atol=1e-4)
        assert np.allclose(a.embedding, b.embedding, atol=1e-5)
    assert policy.act_batch([]) == []


def test_noise_scale_narrows_the_sampled_chunks(policy, random_views, random_state, rng) -> None:
    requests = _requests(rng, random_views, random_state)[:2]
    default, unit = (
        policy.act_batch(requests, generator=_gen(1)),
        policy.act_batch(requests, generator=_gen(1), noise_scale=1.0),
    )
    assert all(np.array_equal(a.canonical, b.canonical) for a, b in zip(default, unit, strict=True))
    # At 0 the generator no longer matters: one chunk per input.
    zero = [policy.act_batch(requests, generator=_gen(s), noise_scale=0.0) for s in (1, 2)]
    assert all(np.array_equal(a.canonical, b.canonical) for a, b in zip(*zero, strict=True))
    assert not np.allclose(zero[0][0].canonical, default[0].canonical)
    with pytest.raises(ValueError, match="noise_scale"):
        policy.act_batch(requests, noise_scale=1.5)


def test_embedding_matches_act(policy, random_views, random_state, rng) -> None:
    r = _requests(rng, random_views, random_state)[0]
    e = policy.embedding(r.views, r.instruction, r.state, r.embodiment)
    assert np.allclose(e, policy.act(r.views, r.instruction, r.state, r.embodiment).embedding, atol=1e-6)
    other = policy.embedding(r.views, "open the drawer", r.state, r.embodiment)
    assert not np.allclose(e, other)


def test_bad_requests_name_the_problem(policy, random_views, rng) -> None:
    views = random_views(rng, ("head",))
    with pytest.raises(ValueError, match="arm7 expects \\(14,\\)"):
        policy.act(views, INSTRUCTION, np.zeros(13), "arm7")
    with pytest.raises(KeyError, match="unknown embodiment"):
        policy.act(views, INSTRUCTION, np.zeros(14), "quadruped")
    with pytest.raises(ValueError, match="unknown views"):
        policy.act({"top": views["head"]}, INSTRUCTION, np.zeros(14), "arm7")


def _train_samples(policy: VLWAPolicy, rng, random_views, random_state) -> list[TrainSample]:
    samples = []
    for i, name in enumerate(("arm7", "biarm", "human", "arm7")):
        emb = get_embodiment(name)
        views = random_views(rng, emb.views)
        state = random_state(rng, name)
        actions = state + 0.05 * rng.normal(size=(16, emb.native_dim)).cumsum(0)
        cams = np.broadcast_to(np.eye(4), (16, 4, 4))
        action, mask = policy.action_space.chunk(emb, actions, state, np.eye(4), cams)
        answer = "the red cube" if i == 3 else None
        samples.append(
            TrainSample(
                composite(views, 64),
                np.array([v in views for v in ("head", "left", "right")]),
                "which object?" if answer else INSTRUCTION,
                name,
                state,
                None if answer else action,
                None if answer else mask,
                answer,
            )
        )
    return samples


def test_training_batch_and_loss(policy, random_views, random_state, rng) -> None:
    samples = _train_samples(policy, rng, random_views, random_state)
    batch = policy.prepare(samples)
    assert batch.has_action.tolist() == [True, True, True, False]
    assert batch.has_vqa.tolist() == [False, False, False, True]
    assert not batch.has_fast.any()  # random_init has no FAST tokenizer
    total, terms = policy.loss(batch, generator=_gen())
    assert set(terms) == {"fm", "vqa", "total"} and torch.isfinite(total)
    total.backward()
    assert all(p.grad is None for p in policy.model.wm.parameters())  # the LAC-WM stays frozen
    assert any(p.grad is not None for p in policy.model.expert.parameters())
    policy.model.zero_grad()
    # Precomputed D_t gives the same loss as computing it on the fly.
    pre = policy.precompute_wm_features(batch)
    assert pre.wm_features is not None
    assert abs(policy.loss(pre, generator=_gen())[1]["total"] - terms["total"]) < 1e-5
    sub = pre[torch.tensor([0, 2])]
    assert len(sub) == 2 and sub.wm_features.shape[0] == 2


def test_fast_targets_when_a_tokenizer_is_attached(policy, random_views, random_state, rng) -> None:
    samples = _train_samples(policy, rng, random_views, random_state)
    plain = policy.prepare(samples)
    chunks = [plain.action[i][:, plain.action_mask[i, 0] == 1].numpy() for i in range(3)]
    fast = FASTTokenizer.train(policy.config.fast, chunks * 10)
    with_fast = VLWAPolicy(policy.config, policy.model, policy.text_tokenizer, policy.normalizer, fast_tokenizer=fast)
    batch = with_fast.prepare(samples)
    assert batch.has_fast.tolist() == [True, True, True, False]
    ids = batch.fast_ids[0][batch.fast_valid[0]].tolist()
    assert np.allclose(fast.decode(ids, 14), chunks[0], atol=0.2)
    assert "fast" in with_fast.loss(batch, generator=_gen())[1]


def test_save_load_reproduces_outputs_exactly(policy, random_views, random_state, rng, tmp_path) -> None:
    x, m = rng.normal(size=(100, 130)), np.ones((100, 130))
    norm = Normalizer({**policy.normalizer.state, "arm7": QuantileStats.fit(x, m)}, dict(policy.normalizer.action))
    info = PolicyInfo("v7", "v6", {"episodes": 12})
    trained = VLWAPolicy(policy.config, policy.model, policy.text_tokenizer, norm, info=info)
    trained.save(tmp_path)
    again = VLWAPolicy.load(tmp_path)
    assert again.info == info and again.config == trained.config
    requests = _requests(rng, random_views, random_state)
    for a, b in zip(
        trained.act_batch(requests, generator=_gen(3)), again.act_batch(requests, generator=_gen(3)), strict=True
    ):
        assert np.array_equal(a.native, b.native) and np.array_equal(a.embedding, b.embedding)
        assert b.version == "v7"


def test_a_bundled_checkpoint_loads_from_memory_as_from_disk(policy, random_views, random_state, rng, tmp_path) -> None:
    policy.save(tmp_path / "ckpt")
    files = read_bundle(bundle(tmp_path / "ckpt"))
    from_disk = VLWAPolicy.load(tmp_path / "ckpt")
    from_memory = VLWAPolicy.from_files(files, networks=VLWAPolicy.networks_for(files))
    requests = _requests(rng, random_views, random_state)
    disk, memory = (p.act_batch(requests, generator=_gen(5)) for p in (from_disk, from_memory))
    for a, b in zip(disk, memory, strict=True):
        assert np.array_equal(a.native, b.native) and np.array_equal(a.embedding, b.embedding)
    with pytest.raises(ValueError, match="sha256"):
        VLWAPolicy.from_files({**files, "weights.safetensors": files["weights.safetensors"][:-1] + b"\0"})
    with pytest.raises(ValueError, match=r"no manifest\.json"):
        VLWAPolicy.from_files({k: v for k, v in files.items() if k != "manifest.json"})
    other = VLWAPolicy.networks_for(read_bundle(_saved(VLWAPolicy.random_init(PolicyConfig(wm=None)), tmp_path / "b")))
    with pytest.raises(RuntimeError, match="state_dict"):  # networks of another architecture
        VLWAPolicy.from_files(files, networks=other)


def _saved(policy: VLWAPolicy, directory) -> bytes:
    policy.save(directory)
    return bundle(directory)


@pytest.mark.parametrize(
    "config",
    [
        PolicyConfig(wm=None),
        PolicyConfig(action_space="padded"),
        PolicyConfig(wm=WMConfig(latent_conditioning=False)),
    ],
    ids=["no-world-model", "no-explicit-alignment", "standard-wm"],
)
def test_ablations_act(config: PolicyConfig, random_views, random_state, rng) -> None:
    p = VLWAPolicy.random_init(config)
    r = p.act(random_views(rng, ("head",)), INSTRUCTION, random_state(rng, "human"), "human", generator=_gen())
    assert r.native.shape == (16, 42) and np.isfinite(r.native).all()
    if config.action_space == "padded":
        assert r.mask[:42].all() and not r.mask[42:].any()
        assert np.allclose(r.native, r.canonical[:, :42])


def test_build_with_a_trained_world_model(policy) -> None:
    torch.manual_seed(3)
    wm = LACWM(policy.config.wm)
    p = VLWAPolicy.build(policy.config, policy.text_tokenizer, policy.normalizer, wm=wm)
    assert all(
        torch.equal(a, b) for a, b in zip(p.model.wm.state_dict().values(), wm.state_dict().values(), strict=True)
    )
    with pytest.raises(ValueError, match="config"):
        VLWAPolicy.build(policy.config, policy.text_tokenizer, policy.normalizer, wm=LACWM(WMConfig(layers=2)))


def test_canonical_targets_use_chunk_relative_poses(policy, random_state, rng) -> None:
    emb = get_embodiment("arm7")
    state = random_state(rng, "arm7")
    actions = np.tile(state, (16, 1))
    cams = np.broadcast_to(np.eye(4), (16, 4, 4))
    target, _ = policy.action_space.chunk(emb, actions, state, np.eye(4), cams)
    ref, _ = canonicalize_chunk(emb, actions, state, np.eye(4), cams)
    assert np.array_equal(target, ref)
    assert np.allclose(target[:, 61:67], 0.0, atol=1e-6)  # the target equals the state: identity pose


def test_object_head_trains_only_on_samples_with_an_offset(random_views, random_state, rng) -> None:
    p = VLWAPolicy.random_init(PolicyConfig(wm=None, lambda_object=1.0))
    samples = _train_samples(p, rng, random_views, random_state)
    offset = np.array([0.1, -0.05, 0.2], np.float32)
    samples[0] = dataclasses.replace(samples[0], object_offset=offset)
    batch = p.prepare(samples)
    assert batch.has_object.tolist() == [True, False, False, False]
    np.testing.assert_array_equal(batch.object_offset[0].numpy(), offset)
    total, terms = p.loss(batch, generator=_gen())
    assert "object" in terms and terms["object"] > 0
    total.backward()
    head = p.model.object_head
    assert head is not None and all(q.grad is not None for q in head.parameters())
    assert {id(q) for q in head.parameters()} <= {id(q) for q in p.trainable_parameters()}
    # Without an offset anywhere the term is absent; without the head (the default) there is no head.
    assert "object" not in p.loss(p.prepare(samples[1:]), generator=_gen())[1]
    assert VLWAPolicy.random_init(PolicyConfig(wm=None)).model.object_head is None
    with pytest.raises(ValueError, match="object_offset"):
        p.prepare([dataclasses.replace(samples[0], object_offset=np.zeros(2))])


def test_object_token_feeds_the_heads_prediction_to_the_expert(random_views, random_state, rng, tmp_path) -> None:
    config = PolicyConfig(wm=None, lambda_object=1.0)
    config = dataclasses.replace(config, expert=dataclasses.replace(config.expert, object_token=True))
    p = VLWAPolicy.random_init(config)
    samples = _train_samples(p, rng, random_views, random_state)
    samples[0] = dataclasses.replace(samples[0], object_offset=np.array([0.1, -0.05, 0.2], np.float32))
    total, terms = p.loss(p.prepare(samples), generator=_gen())
    assert {"fm", "object"} <= set(terms)
    total.backward()
    assert p.model.expert.object_in is not None and p.model.expert.object_in.weight.grad is not None
    # The token is detached: with the object term off, flow matching alone leaves the head untouched.
    p.model.zero_grad()
    p.loss(p.prepare(samples[1:]), generator=_gen())[0].backward()
    assert all(q.grad is None or not q.grad.any() for q in p.model.object_head.parameters())
    # The chunk reads the head: other head weights, another chunk; save/load keeps it exactly.
    emb = get_embodiment("arm7")
    views, state = random_views(rng, emb.views), random_state(rng, "arm7")
    before = p.act(views, INSTRUCTION, state, "arm7", generator=_gen()).canonical
    p.save(tmp_path / "p")
    loaded = VLWAPolicy.load(tmp_path / "p")
    assert np.array_equal(loaded.act(views, INSTRUCTION, state, "arm7", generator=_gen()).canonical, before)
    with torch.no_grad():
        p.model.object_head.mlp[-1].bias.add_(1.0)
    assert not np.allclose(p.act(views, INSTRUCTION, state, "arm7", generator=_gen()).canonical, before)
    with pytest.raises(ValueError, match="object_token"):
        PolicyConfig(wm=None, expert=config.expert)


def test_wm_drop_hides_d_t_from_the_expert_in_training_only(random_views, random_state, rng) -> None:
    config = PolicyConfig()
    config = dataclasses.replace(config, expert=dataclasses.replace(config.expert, wm_drop=0.99))
    p = VLWAPolicy.random_init(config, seed=0)
    batch = p.precompute_wm_features(p.prepare(_train_samples(p, rng, random_views, random_state)))
    other = dataclasses.replace(batch, wm_features=torch.randn(batch.wm_features.shape, generator=_gen(3)))

    def fm(b) -> float:
        return p.loss(b, generator=_gen())[1]["fm"]

    p.model.train()
    assert fm(batch) == fm(other)  # (seeded) every chunk's D_t hidden: the features change nothing
    p.model.eval()
    assert fm(batch) != fm(other)  # outside training the expert always reads D_t
    with pytest.raises(ValueError, match="wm_drop"):
        dataclasses.replace(config.expert, wm_drop=1.0)
