"""A rollout worker process: N env slots, one Zenoh session, presence, heartbeats, operator control.

Start-up order: join Zenoh (retrying until a router answers), declare the liveliness token, close as
incomplete any episode a killed predecessor left behind (and send its summary), start the slots, then
subscribe to the edge's control keys. Shutdown (`stop`) cuts the running episodes short (recorded
as incomplete) and leaves the network.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from datetime import UTC, datetime

import zenoh

from services.sim_env.rollout.control import ControlMessage
from services.sim_env.rollout.link import Link
from services.sim_env.rollout.recorder import recover_leftovers
from services.sim_env.rollout.slot import EnvSlot
from services.sim_env.settings import SimSettings
from shared.wire import keys
from shared.wire.schemas.heartbeat import Heartbeat
from shared.wire.schemas.operator import EmergencyStop, Pause, Resume
from shared.wire.transport import Presence, Subscription, open_session, publish

log = logging.getLogger(__name__)

ROLE = "sim_env"
ALL_ENVS = "all"
_FOR_ALL = (Pause, Resume, EmergencyStop)


class RolloutWorker:
    def __init__(self, settings: SimSettings) -> None:
        self.cfg = settings
        self.stop = threading.Event()
        self.directory = settings.data_dir / settings.node_id
        self.slots: list[EnvSlot] = []
        self.counts: Counter[str] = Counter()
        self.link: Link | None = None

    def run(self) -> int:
        """Run until `stop` is set or every env has played its episodes; the exit status."""
        self.directory.mkdir(parents=True, exist_ok=True)
        session = self._join()
        if session is None:
            return 0
        link = self.link = Link(session, self.cfg.zenoh.mode, self.cfg.max_backlog)
        presence = Presence(session, ROLE, self.cfg.node_id)
        for recovered in recover_leftovers(self.directory):
            env_id = recovered.summary.env_id
            link.send(keys.episodes(self.cfg.edge_id, env_id), recovered.summary, until_heard=True)
            self.counts["recovered_incomplete"] += 1
        self.slots = [EnvSlot(i, self.cfg, link, self.stop, self.directory).start() for i in range(self.cfg.num_envs)]
        for slot in self.slots:
            slot.ready.wait()
        control = Subscription(
            session, keys.control_of_edge(self.cfg.edge_id), ControlMessage, self._on_control, name="sim-control"
        )
        heartbeat = threading.Thread(target=self._heartbeats, args=(session,), name="heartbeat", daemon=True)
        heartbeat.start()
        log.info(
            "%s: %d envs (%s, %s split) feeding %s; policy at %s", self.cfg.node_id, self.cfg.num_envs,
            ", ".join(self.cfg.tasks), self.cfg.split, self.cfg.edge_id, self.cfg.inference_url,
        )  # fmt: skip
        try:
            while not self.stop.is_set() and not all(s.done.is_set() for s in self.slots):
                self.stop.wait(0.2)
        finally:
            self.stop.set()
            for slot in self.slots:
                slot.thread.join(timeout=30)
            heartbeat.join(timeout=5)
            link.flush()
            if link.up():  # the final figures
                publish(session, keys.heartbeat(ROLE, self.cfg.node_id), self.heartbeat())
            control.close()
            presence.close()
            session.close()
        failed = [s.env_id for s in self.slots if s.error is not None]
        return 1 if failed else 0

    def _join(self) -> zenoh.Session | None:
        """A Zenoh session, retried until a router answers (or the worker is stopped)."""
        while not self.stop.is_set():
            try:
                return open_session(self.cfg.zenoh)
            except ConnectionError as exc:
                log.warning("%s; retrying", exc)
                self.stop.wait(1.0)
        return None

    def _on_control(self, msg: ControlMessage, key: str) -> None:
        cmd = msg.root
        target = key.rsplit("/", 1)[-1]
        if target == ALL_ENVS:
            if not isinstance(cmd, _FOR_ALL):
                log.warning("refused %s on %s: only pause, resume and estop go to every env", cmd.kind, key)
                self.counts["control_refused"] += 1
                return
            for slot in self.slots:
                if slot.control is not None:
                    slot.control.apply(cmd)
            return
        slot = next((s for s in self.slots if s.env_id == target), None)
        if slot is None or slot.control is None:
            return  # another worker's env on the same edge
        named = getattr(cmd, "env_id", None)
        if named is not None and named != target:
            log.warning("refused %s for %s sent on %s's control key", cmd.kind, named, target)
            self.counts["control_refused"] += 1
            return
        slot.control.apply(cmd)

    def stats(self) -> dict[str, float]:
        total: Counter[str] = Counter()
        for slot in self.slots:
            total.update(slot.stats())
            if slot.policy is not None:
                total.update({f"inference_{k}": v for k, v in slot.policy.counts.items()})
            if slot.operator is not None:
                total.update({f"operator_{k}": v for k, v in slot.operator.counts.items()})
                total.update({f"operator_{k}": v for k, v in slot.operator.api.counts.items()})
            if slot.control is not None:
                total.update({f"control_{k}": v for k, v in slot.control.counts.items()})
            if slot.ahead is not None:
                total.update({f"ahead_{k}": v for k, v in slot.ahead.counts.items()})
        total.update(self.counts)
        if self.link is not None:
            total.update({f"zenoh_{k}": v for k, v in self.link.counts.items()})
            total["zenoh_backlog"] = self.link.backlog
        finished = total["episodes"] - total["incomplete"]
        total["success_rate"] = total["successes"] / finished if finished else 0.0
        return {k: float(v) for k, v in total.items()}

    def heartbeat(self) -> Heartbeat:
        versions = [s.versions for s in self.slots if s.versions is not None]
        residual = [r for _, r in versions if r is not None]
        return Heartbeat(
            role=ROLE,
            node_id=self.cfg.node_id,
            sent_at=datetime.now(UTC),
            vlwa_version=max((v for v, _ in versions), default=None),
            residual_versions={self.cfg.edge_id: max(residual)} if residual else {},
            stats=self.stats(),
        )

    def _heartbeats(self, session: zenoh.Session) -> None:
        key = keys.heartbeat(ROLE, self.cfg.node_id)
        while not self.stop.is_set():
            try:
                assert self.link is not None
                self.link.flush()
                if self.link.up():
                    publish(session, key, self.heartbeat(), block=False)
            except Exception:  # a heartbeat is best effort; the next one may get through
                log.exception("heartbeat failed")
            self.stop.wait(self.cfg.heartbeat_interval_s)
