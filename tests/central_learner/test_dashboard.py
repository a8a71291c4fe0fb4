"""The dashboard in headless Chromium (playwright, `tests.browser`) against a real central learner."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
import zenoh
from playwright.sync_api import Page, expect

from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.transport import Presence, publish
from tests.browser import browser_page
from tests.central_learner.conftest import wait_until

pytestmark = pytest.mark.slow


@pytest.fixture
def page() -> Iterator[Page]:
    with browser_page() as p:
        yield p


def _beat(session: zenoh.Session, role: str, node: str, version: int | None, **stats: float) -> None:
    hb = Heartbeat(role=role, node_id=node, sent_at=datetime.now(UTC), vlwa_version=version, stats=stats)  # type: ignore[arg-type]
    publish(session, keys.heartbeat(role, node), hb)


def test_the_page_shows_nodes_and_the_current_version_and_follows_a_publish_live(
    page: Page, central: Callable[..., Any], base_policy: Path, policy_blob: Callable[[int], bytes],
    zenoh_client: Callable[[], zenoh.Session],
) -> None:  # fmt: skip
    svc = central(TANDEM_CENTRAL_INITIAL_CHECKPOINT=str(base_policy)).start()
    session = zenoh_client()
    presence = [Presence(session, "inference", "inf-0"), Presence(session, "edge_actor", "edge-0")]
    _beat(session, "inference", "inf-0", 1, requests=3.0)
    _beat(session, "edge_actor", "edge-0", 1, success_rate=0.5, intervention_rate=0.25, episodes=4.0)
    wait_until(lambda: len(svc.state()["nodes"]["nodes"]) == 3, what="central, inference and edge seen")

    page.goto(svc.url)
    expect(page.locator("#current-version")).to_have_text("v1")
    expect(page.locator("#connection")).to_have_text("live")
    inf = page.locator('#nodes tr[data-node="inference/inf-0"]')
    expect(inf).to_contain_text("live")
    expect(inf.locator("td.served")).to_have_text("v1")
    expect(page.locator('#nodes tr[data-node="edge_actor/edge-0"]')).to_contain_text("success_rate 50%")
    expect(page.locator('#rates [data-edge="edge-0"]')).to_contain_text("25%")
    expect(page.locator('#versions tr[data-version="1"]')).to_contain_text("published")

    # A new version, published through the admin API, appears without a reload; so do the nodes' swaps.
    page.evaluate("window.__same_page = true")
    svc.publish(svc.upload(policy_blob(7)))
    expect(page.locator("#current-version")).to_have_text("v2")
    expect(page.locator('#versions tr[data-version="2"]')).to_contain_text("published")
    expect(page.locator('#versions tr[data-version="1"]')).to_contain_text("superseded")
    entry = page.locator('#timeline .entry[data-version="2"]')
    expect(entry).to_contain_text("waiting for: edge_actor/edge-0, inference/inf-0")
    expect(inf.locator("td.served")).to_have_class("served behind")
    _beat(session, "inference", "inf-0", 2)
    expect(entry.locator('.bar[data-node="inference/inf-0"]')).to_contain_text(" s")
    expect(inf.locator("td.served")).to_have_text("v2")
    _beat(
        session, "edge_actor", "edge-0", 2, success_rate=0.75, intervention_rate=0.0, autonomous_rate=0.5, episodes=4.0
    )
    expect(entry.locator(".muted", has_text="waiting for")).to_have_count(0)
    expect(page.locator('#rates [data-edge="edge-0"] td.autonomous').last).to_have_text("50%")
    assert page.evaluate("window.__same_page") is True  # never reloaded
    for p in presence:
        p.close()
    expect(inf).to_contain_text("gone")
