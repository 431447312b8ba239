"""The Application: one d2caf instance composed from its configuration (paper Fig. 2).

:meth:`Application.build` turns an :class:`~d2caf.config.InstanceConfig` into the running parts:
the codec registry, the world model and its store, the CommunicationsManager with one data stream
per configured stream, the TaskManager with the task dictionary, the CollaboratorManager and the
coalition protocol. :meth:`Application.step` is the functional core's one entry point: given the
time, it receives and merges what arrived (recording every change in the world model before it is
acted upon or rebroadcast), runs the coalition protocol and sends what the links allow. The
asyncio shell (:mod:`d2caf.runtime.runner`) and the simulator call the same ``step``.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from d2caf.adapter import VehicleAdapter
from d2caf.agent import Agent
from d2caf.allocation.base import Allocator
from d2caf.allocation.binding import AgentAllocation
from d2caf.allocation.channel import deliver, outgoing_messages
from d2caf.anti_entropy import (
    DIGEST_KEY,
    AntiEntropy,
    AntiEntropySettings,
)
from d2caf.app_streams import build_stream, build_transport, counter_key, replay_key
from d2caf.coalition import Coalition
from d2caf.codec import CodecRegistry, load_codec_set
from d2caf.collaborators import CollaboratorChange, CollaboratorManager, Liveness
from d2caf.comms import CommunicationsManager, StepReport
from d2caf.config import AgentConfig, InstanceConfig
from d2caf.decomposer import Decomposer
from d2caf.errors import ConfigError, D2cafError, PluginError
from d2caf.plugins import PluginRegistry
from d2caf.plugins import registry as default_plugins
from d2caf.tasks import Task, TaskArea, TaskId, TaskManager, TaskTransition
from d2caf.transport import Transport
from d2caf.waterspace import RESERVATION_KEY
from d2caf.waterspace_routes import attach
from d2caf.world import Event, MemoryStore, Store, WorldModel

__all__ = ["AppReport", "Application"]

_REPLAY_SAVE_S = 10.0
"""How often the replay windows of the peers are saved (a crash may forget this much)."""

_OUTCOMES = frozenset({"done", "failed", "abandoned", "cancelled"})
_REANNOUNCE_TIMES = 3
_REANNOUNCE_GROWTH = 3
"""An announced task or outcome goes out this many times in all: again 1 and 3 status periods
apart (the repeats span 4 periods). The repeats carry news fast through a lost frame or two;
what a peer misses of all of them, anti-entropy tells it later (d2caf.anti_entropy). A fourth
send, as before the digests, would put the default mission over its 30 B per instance per
minute with them."""
_REANNOUNCE_SPAN_PERIODS = sum(_REANNOUNCE_GROWTH**k for k in range(_REANNOUNCE_TIMES - 1))


@dataclass
class AppReport:
    """What one step did: the link report, and the world-model sequence numbers recorded."""

    link: StepReport
    recorded: list[int] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


class Application:
    """One instance: managers, world model, links. Build it with :meth:`build`."""

    def __init__(
        self,
        config: InstanceConfig,
        *,
        registry: CodecRegistry,
        comms: CommunicationsManager,
        world: WorldModel,
        tasks: TaskManager | None,
        collaborators: CollaboratorManager,
        coalition: Coalition,
        agents: Sequence[Agent] = (),
        allocations: Sequence[AgentAllocation] = (),
    ) -> None:
        self.config = config
        self.id = config.id
        self.registry = registry
        self.comms = comms
        self.world = world
        self.tasks = tasks
        self.collaborators = collaborators
        self.coalition = coalition
        self.agents = list(agents)
        self.allocations = {allocation.agent.name: allocation for allocation in allocations}
        self._replay_saved_s: float | None = None
        self._reannounce: dict[tuple[str, TaskId], tuple[float, int]] = {}
        grace_s = (_REANNOUNCE_SPAN_PERIODS + 1) * config.status_period_s  # a Task's repeats
        self.decomposer = Decomposer(config.id, grace_s=grace_s, workers=config.workers)
        self.anti_entropy: AntiEntropy | None = None
        """Digests and pushes (:mod:`d2caf.anti_entropy`), when the instance has tasks and its
        message sets carry ``d2caf.Digest``."""
        carried = registry.keys()
        if tasks is not None and DIGEST_KEY in carried:
            settings = AntiEntropySettings.for_status_period(config.status_period_s)
            self.anti_entropy = AntiEntropy(config.id, settings)
        self.waterspace = attach(self, config.waterspace, config.status_period_s)
        self._closed = False

    # -- composition ------------------------------------------------------------------------------
    @classmethod
    def build(
        cls,
        config: InstanceConfig,
        *,
        plugins: PluginRegistry = default_plugins,
        transports: Mapping[str, Transport] | None = None,
        store: Store | None = None,
        adapters: Mapping[str, VehicleAdapter] | None = None,
    ) -> Application:
        """Compose an instance. ``transports`` replaces configured ones by stream name (the
        simulator passes its in-memory transports); ``adapters`` replaces configured adapters by
        agent name (the simulator's adapters on in-memory vehicle links); ``store`` replaces the
        configured store.

        The configuration was checked when it was loaded (:func:`~d2caf.config.load_config`),
        the parameters of every plugin that declares them included. Should building still fail
        (a socket that cannot bind, a plugin that refuses its parameters), everything opened
        here is closed again (vehicle links, transports, the store) before the error goes on;
        what the caller passed in is the caller's to close, but for the store."""
        given_transports = transports or {}
        given_adapters = adapters or {}
        dictionary = (
            plugins.load("tasks", config.task_dictionary) if config.task_dictionary else None
        )
        with contextlib.ExitStack() as opened:
            registry = CodecRegistry()
            sets = {name: load_codec_set(name, plugins) for name in config.message_sets}
            for codec_set in sets.values():
                registry.register_set(codec_set)
            world = WorldModel(store if store is not None else _open_store(config))
            opened.callback(_close_quietly, world.close)
            comms = CommunicationsManager(registry, config.id)
            for stream_config in config.streams:
                transport = given_transports.get(stream_config.name)
                if transport is None:
                    transport = build_transport(stream_config, config, plugins)
                    opened.callback(_close_quietly, transport.close)
                stream_set = sets.get(stream_config.message_set)  # by key: d2caf-wide is d2caf
                comms.add_stream(
                    build_stream(stream_config, transport, registry, world, config.id, stream_set)
                )
            agents: list[Agent] = []
            for agent in config.agents:
                if dictionary is None:  # parse_config reports it; a hand-made config may not
                    raise ConfigError(f"{config.source}: task_dictionary: agents need one")
                adapter = given_adapters.get(agent.name)
                if adapter is None:
                    adapter = _adapter(agent, plugins)
                    opened.callback(_close_quietly, adapter.close)
                agents.append(
                    Agent(
                        agent.name,
                        agent.vehicle_id,
                        adapter,
                        dictionary,
                        status_period_s=config.status_period_s,
                        parallel=config.parallel,
                    )
                )
            app = cls(
                config,
                registry=registry,
                comms=comms,
                world=world,
                tasks=TaskManager(dictionary, config.id) if dictionary is not None else None,
                collaborators=CollaboratorManager(
                    config.id,
                    stale_after_s=config.collaborators.stale_after_s,
                    lost_after_s=config.collaborators.lost_after_s,
                ),
                coalition=Coalition(
                    config.id,
                    0,
                    sync_period_s=config.coalition.sync_period_s,
                    consensus_window_s=config.coalition.consensus_window_s,
                    member_timeout_s=config.coalition.member_timeout_s,
                    max_sync_s=config.coalition.max_sync_s,
                ),
                agents=agents,
                allocations=_allocations(config, plugins, dictionary, agents),
            )
            app._restore()
            opened.pop_all()  # built: from now on the application closes what it holds
        return app

    def _restore(self) -> None:
        """A reopened store: take back the tasks and collaborators it holds."""
        if self.tasks is not None:
            self.tasks.restore(state for state in self.world.tasks().values())
            if self.anti_entropy is not None:
                for task in (*self.tasks.tasks, *self.tasks.pending_tasks()):
                    self.anti_entropy.observe(task, -math.inf)
        self.collaborators.restore(self.world.collaborators().values())
        # what was queued here died with the process: the first step says again the tasks
        # created here and the outcomes of our vehicles (a new instance has none)
        self._catch_up(-math.inf, -math.inf, orphans=False)

    # -- the step ------------------------------------------------------------------------------------
    def step(self, now_s: float) -> AppReport:
        """Receive and merge, record, run the coalition protocol, send what the links allow."""
        link = self.comms.step(now_s)
        report = AppReport(link)
        events: list[Event] = []
        for _stream, source, key, message in link.received:
            try:
                events.extend(self._merge(source, key, message, now_s))
            except D2cafError as exc:  # one bad message must not stop the others
                report.errors.append(f"{key} from {source}: {exc}")
        events.extend(self._collaborator_events(self.collaborators.step(now_s)))
        outgoing: list[tuple[str, dict[str, Any]]] = []
        for agent in self.agents:
            self._step_agent(agent, now_s, report, events, outgoing)
        for transition in self.decomposer.step(self.tasks, self.agents, self.collaborators, now_s):
            cause = "decomposed here" if transition.key == "d2caf.Task" else "its parent cancelled"
            events.append(self._task_event(transition.task, now_s, self.id, cause))
            outgoing.append((transition.key, transition.message))
        events.extend(self.decomposer.tree_events(self.tasks, now_s))  # derived: recorded only
        report.errors.extend(self.decomposer.take_problems())
        if self.waterspace is not None:
            outgoing.extend(self.waterspace.step(now_s, self.agents, self.tasks))
        if events:
            report.recorded = self.world.record(events)  # durable before anything is sent
        for key, message in outgoing:
            self._send(key, message, now_s, report)
            self._note_outcome(key, message, now_s)
        for key, message in self._reannouncements(now_s):
            self._send(key, message, now_s, report)
        for key, message in self._anti_entropy(now_s, outgoing):
            self._send(key, message, now_s, report)
        for sync in self.coalition.step(now_s):
            self._send("d2caf.Sync", sync, now_s, report)
        self._save_replay_state(now_s)
        return report

    def _step_agent(
        self,
        agent: Agent,
        now_s: float,
        report: AppReport,
        events: list[Event],
        outgoing: list[tuple[str, dict[str, Any]]],
    ) -> None:
        """One agent's step and its allocator's: their events and messages join the step's."""
        self.coalition.set_capabilities(agent.capability_bits(now_s))
        done = agent.step(now_s, self.tasks, self.coalition.squad_size)
        report.errors.extend(done.errors)
        for transition in done.transitions:
            events.append(self._task_event(transition.task, now_s, self.id, agent.name))
            outgoing.append((transition.key, transition.message))
        outgoing.extend(done.messages)
        allocation = self.allocations.get(agent.name)
        if allocation is not None and self.tasks is not None:
            decided = allocation.step(self.tasks, self.collaborators, now_s)
            report.errors.extend(decided.errors)
            for transition in decided.transitions:
                events.append(self._task_event(transition.task, now_s, self.id, agent.name))
                outgoing.append((transition.key, transition.message))
            outgoing.extend(outgoing_messages(allocation.allocator, now_s, report.errors))

    def _note_outcome(self, key: str, message: Mapping[str, Any], now_s: float) -> None:
        """A task created here, and an outcome announced here (done, failed, abandoned,
        cancelled), are said again a few times at growing intervals: on a lossy broadcast link
        one lost frame must not leave a peer without the task, or believing it is still being
        worked (nothing else would ever tell it)."""
        if key == "d2caf.TaskUpdate" and message.get("state") not in _OUTCOMES:
            return
        if key not in ("d2caf.TaskUpdate", "d2caf.Task"):
            return
        try:
            task_id = TaskId.from_message(message["task_id"])
        except (KeyError, TypeError, ValueError, D2cafError):
            return
        self._reannounce[(key, task_id)] = (now_s + self.config.status_period_s, 1)

    def _catch_up(self, since_s: float, now_s: float, *, orphans: bool = True) -> None:
        """Announce again, from now, the tasks created here and the outcomes of this instance's
        vehicles that changed since ``since_s``: a peer heard again after a silence (killed and
        restarted, or cut off by a partition) missed whatever was said meanwhile, and nothing
        else would ever tell it (the usual repeats are over by then). With ``orphans``, also
        those whose creator or holder is not heard any more: no one else would say them."""
        if self.tasks is None:
            return
        own = {self.id, *(agent.vehicle_id for agent in self.agents)}

        def ours(instance: int | None) -> bool:
            if instance is None or instance in own:
                return instance is not None
            if not orphans or self.collaborators.get(instance) is None:
                return False
            return self.collaborators.liveness(instance, now_s) is not Liveness.ALIVE

        for task in self.tasks.tasks:
            if task.updated_s < since_s:
                continue
            if ours(task.id.creator):
                self._reannounce[("d2caf.Task", task.id)] = (now_s, 1)
            if task.state.value in _OUTCOMES and ours(task.vehicle):
                self._reannounce[("d2caf.TaskUpdate", task.id)] = (now_s, 1)

    def _reannouncements(self, now_s: float) -> list[tuple[str, dict[str, Any]]]:
        if self.tasks is None or not self._reannounce:
            return []
        out: list[tuple[str, dict[str, Any]]] = []
        for (key, task_id), (due_s, count) in list(self._reannounce.items()):
            if due_s > now_s:
                continue
            message: dict[str, Any] | None
            if key == "d2caf.Task":
                task = self.tasks.get(task_id)
                message = None if task is None else self.tasks.task_message(task_id)
            else:
                message = self.tasks.update_message(task_id)
            if message is None or count >= _REANNOUNCE_TIMES:
                del self._reannounce[(key, task_id)]
                continue
            out.append((key, message))
            self._reannounce[(key, task_id)] = (
                now_s + self.config.status_period_s * _REANNOUNCE_GROWTH**count,
                count + 1,
            )
        return out

    def _anti_entropy(
        self, now_s: float, outgoing: Sequence[tuple[str, Mapping[str, Any]]]
    ) -> list[tuple[str, dict[str, Any]]]:
        """Pushes for the digests heard, and our own digest when it is due: with a Status
        (it rides in the Status's frame for a few bits) or, with no agent here, alone."""
        if self.anti_entropy is None or self.tasks is None:
            return []
        out = self.anti_entropy.pushes(self.tasks, now_s)
        riding = not self.agents or any(key == "d2caf.Status" for key, _ in outgoing)
        if self.anti_entropy.digest_due(now_s, riding=riding):
            out.append((DIGEST_KEY, self.anti_entropy.digest_message(self.tasks, now_s)))
        return out

    def _save_replay_state(self, now_s: float, *, every_s: float = _REPLAY_SAVE_S) -> None:
        # after a crash, frames heard since the last save could be replayed once: keep that short
        if self._replay_saved_s is not None and now_s - self._replay_saved_s < every_s:
            return
        self._replay_saved_s = now_s
        for stream in self.comms.streams().values():
            self.world.meta_set(replay_key(stream.name), stream.frames.replay_state())

    def execute(self, agent_name: str, task_id: TaskId, *, now_s: float) -> Task:
        """An allocator's decision: the agent claims and starts the task (recorded, then sent)."""
        agent = next((a for a in self.agents if a.name == agent_name), None)
        if agent is None:
            known = ", ".join(a.name for a in self.agents) or "none"
            raise ConfigError(f"{self.config.source}: no agent {agent_name!r}; agents: {known}")
        transitions = agent.execute(task_id, self._task_manager(), now_s)
        self.world.record(
            [self._task_event(t.task, now_s, self.id, agent.name) for t in transitions]
        )
        for transition in transitions:
            self.comms.send(transition.key, transition.message, now_s=now_s)
        return transitions[-1].task

    def _merge(
        self, source: int, key: str, message: Mapping[str, Any], now_s: float
    ) -> list[Event]:
        before = self.collaborators.get(source)
        changes = self.collaborators.heard(source, key, message, now_s)
        if before is not None and any(c.cause == "revived" for c in changes[:1]):
            # it may have missed, before it fell silent, the last repeats of what was said
            # shortly before: catch it up on everything whose repeats were not over by then
            horizon_s = self.config.status_period_s * (_REANNOUNCE_SPAN_PERIODS + 1)
            self._catch_up(before.last_heard_s - horizon_s, now_s)
            if self.waterspace is not None:
                self.waterspace.catch_up(now_s)
        events = self._collaborator_events(changes)
        self.coalition.on_heard(source, now_s)
        if self.waterspace is not None:  # its reservations live on while it talks
            self.waterspace.heard_from(source, now_s)
        deliver((a.allocator for a in self.allocations.values()), source, key, message, now_s)
        if key == "d2caf.Sync":
            self.coalition.on_sync(message, now_s)
        elif key == RESERVATION_KEY and self.waterspace is not None:
            self.waterspace.heard(message, now_s, source=source)
        elif key == DIGEST_KEY and self.anti_entropy is not None:
            self.anti_entropy.heard_digest(message, source=source, now_s=now_s)
        elif self.tasks is not None and key in ("d2caf.Task", "d2caf.TaskUpdate"):
            merge = self.tasks.merge_task if key == "d2caf.Task" else self.tasks.merge_update
            change = merge(message, source=source, now_s=now_s)
            if change is not None:
                events.append(
                    self._task_event(change.task, now_s, source, f"heard {key} from {source}")
                )
            if self.anti_entropy is not None:
                self.anti_entropy.heard_task(key, message, self.tasks, source=source, now_s=now_s)
        return events

    def _collaborator_events(self, changes: list[CollaboratorChange]) -> list[Event]:
        # the data is the collaborator's whole state, what CollaboratorManager.restore takes back
        return [
            Event(change.time_s, "collaborator", change.subject, change.state, None, change.cause)
            for change in changes
        ]

    def _task_event(self, task: Task, now_s: float, source: int | None, cause: str) -> Event:
        if self.anti_entropy is not None:  # every task change passes here
            self.anti_entropy.observe(task, now_s)
        return Event(now_s, "task", f"task:{task.id}", task.as_dict(), source, cause)

    def _send(self, key: str, message: Mapping[str, Any], now_s: float, report: AppReport) -> None:
        try:
            self.comms.send(key, message, now_s=now_s)
        except D2cafError as exc:
            report.errors.append(f"send {key}: {exc}")

    # -- operator actions ------------------------------------------------------------------------
    def inject_task(
        self,
        task_type: str,
        east_m: float,
        north_m: float,
        *,
        now_s: float,
        priority: int = 3,
        area: TaskArea | None = None,
        parameter: int | None = None,
    ) -> Task:
        """A new task created here (an operator's, or this vehicle's): recorded, then sent."""
        transition = self._task_manager().create(
            task_type,
            east_m,
            north_m,
            now_s=now_s,
            priority=priority,
            area=area,
            parameter=parameter,
        )
        return self._commit(transition, now_s, "created here")

    def cancel_task(self, task_id: TaskId, *, now_s: float) -> Task:
        """An operator's cancel (a task tree's open children with it): recorded, then announced."""
        tree = self._task_manager().cancel_tree(task_id, vehicle=self.id, now_s=now_s)
        committed = [self._commit(transition, now_s, "cancelled here") for transition in tree]
        return committed[0]

    def _task_manager(self) -> TaskManager:
        if self.tasks is None:
            raise ConfigError(f"{self.config.source}: task_dictionary: missing (no tasks here)")
        return self.tasks

    def _commit(self, transition: TaskTransition, now_s: float, cause: str) -> Task:
        # the world model first: a change is durable before it goes on the air
        self.world.record([self._task_event(transition.task, now_s, self.id, cause)])
        self.comms.send(transition.key, transition.message, now_s=now_s)
        self._note_outcome(transition.key, transition.message, now_s)
        return transition.task

    # -- lifecycle ------------------------------------------------------------------------------
    def next_wakeup_s(self, now_s: float) -> float:
        return min(self.comms.next_wakeup_s(now_s), self.coalition.next_event_s(), now_s + 1.0)

    def close(self, now_s: float | None = None) -> None:
        """Tell the vehicles, persist frame counters, close transports and the store; safe twice."""
        if self._closed:
            return
        self._closed = True
        for agent in self.agents:
            # a vehicle that cannot be told must not keep the store open
            with contextlib.suppress(D2cafError):
                agent.close(now_s)
        for stream in self.comms.streams().values():
            self.world.meta_set(counter_key(stream.name), stream.frames.next_counter)
            self.world.meta_set(replay_key(stream.name), stream.frames.replay_state())
            stream.transport.close()
        self.world.close()


def _open_store(config: InstanceConfig) -> Store:
    if config.world.store != "sqlite":
        return MemoryStore()
    path = config.world.path
    if path is None:  # parse_config reports it; an InstanceConfig made by hand may lack it
        raise ConfigError(f"{config.source}: world.path: missing")
    # the shell's store, imported only when asked for: an instance on the memory store never
    # loads sqlite3
    from d2caf.runtime.sqlite_store import SQLiteStore

    return SQLiteStore(path, create_parent=True)


def _close_quietly(close: Callable[[], object]) -> None:
    """Close one part while building failed: its own error must not hide the first one."""
    with contextlib.suppress(D2cafError):
        close()


def _allocations(
    config: InstanceConfig, plugins: PluginRegistry, dictionary: Any, agents: Sequence[Agent]
) -> list[AgentAllocation]:
    """One allocator per agent, from the configured plugin (its parameters were checked when
    the configuration was loaded, if it declares them)."""
    if config.allocator is None or dictionary is None:
        return []
    factory = plugins.load("allocators", config.allocator.kind)
    own = frozenset({config.id, *(agent.vehicle_id for agent in agents)})
    allocations = []
    for agent in agents:
        allocator = factory(dict(config.allocator.params))
        if not isinstance(allocator, Allocator):
            raise PluginError(
                f"allocators plugin {config.allocator.kind!r} did not give an Allocator"
            )
        allocations.append(
            AgentAllocation(
                agent,
                allocator,
                dictionary,
                announcement_period_s=config.status_period_s,
                alive_within_s=config.collaborators.stale_after_s,
                exclude=own,
                period_s=config.allocation_period_s,
            )
        )
    return allocations


def _adapter(agent: AgentConfig, plugins: PluginRegistry) -> VehicleAdapter:
    factory = plugins.load("adapters", agent.adapter.kind)
    adapter = factory(agent.adapter.params, vehicle_id=agent.vehicle_id, name=agent.name)
    if not isinstance(adapter, VehicleAdapter):
        raise PluginError(f"adapters plugin {agent.adapter.kind!r} did not give a VehicleAdapter")
    return adapter
