"""How an instance builds its data streams from its configuration: the transport plugin, the
frame codec whose counters are reserved in the world model before use (a restart never reuses
one), the replay state, and the queue policies of the messages the core sends on its own
(anti-entropy digests, allocators' messages, waterspace reservations)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from d2caf.allocation.channel import ALLOCATOR_QUEUE_POLICIES
from d2caf.anti_entropy import DIGEST_KEY, DIGEST_QUEUE_POLICY
from d2caf.codec import CodecRegistry, CodecSet
from d2caf.comms import DataStream
from d2caf.config import InstanceConfig, StreamConfig
from d2caf.errors import ConfigError, PluginError
from d2caf.link.frames import FrameCodec, FrameConfig
from d2caf.link.queue import OutgoingQueues, QueuePolicy
from d2caf.plugins import PluginRegistry
from d2caf.transport import Transport
from d2caf.waterspace import RESERVATION_KEY, RESERVATION_QUEUE_POLICY
from d2caf.world import WorldModel

_COUNTER_RESERVE = 64
"""Frame counters are persisted in blocks: a restart skips at most this many, never reuses one."""


def counter_key(stream: str) -> str:
    return f"frames.{stream}.next_counter"


def replay_key(stream: str) -> str:
    return f"frames.{stream}.replay"


def build_transport(
    stream: StreamConfig, config: InstanceConfig, plugins: PluginRegistry
) -> Transport:
    factory = plugins.load("transports", stream.transport.kind)
    transport = factory(stream.transport.params, node=config.id, name=stream.name)
    if not isinstance(transport, Transport):
        raise PluginError(f"transports plugin {stream.transport.kind!r} did not give a Transport")
    return transport


class _CountingFrames(FrameCodec):
    """A FrameCodec that reserves its counters in the world model before using them."""

    def __init__(self, world: WorldModel, stream: str, *args: Any, **kwargs: Any) -> None:
        self._world = world
        self._stream = stream
        super().__init__(*args, **kwargs)
        self._reserved = self.next_counter

    def build(self, *args: Any, **kwargs: Any) -> Any:
        if self.next_counter >= self._reserved:
            # committed before the frame exists: a restart never reuses a counter
            self._reserved = self.next_counter + _COUNTER_RESERVE
            self._world.meta_set(counter_key(self._stream), self._reserved)
        return super().build(*args, **kwargs)


def build_stream(
    stream: StreamConfig,
    transport: Transport,
    registry: CodecRegistry,
    world: WorldModel,
    local_id: int,
    codec_set: CodecSet | None = None,
) -> DataStream:
    """The stream: its frames of ``codec_set`` (the set its ``message_set`` key gave), else of
    the registry's set of that name."""
    if codec_set is None:
        codec_set = registry.find_set(stream.message_set)
    frame_config = FrameConfig(**stream.frame)
    link_bytes = getattr(transport, "frame_bytes", None)
    if isinstance(link_bytes, int) and frame_config.frame_bytes > link_bytes:
        # every frame longer than the link takes would be refused at each send, for ever
        raise ConfigError(
            f"streams.{stream.name}.frame.frame_bytes: {frame_config.frame_bytes} is more than "
            f"its transport carries ({link_bytes}); lower it or set the transport's frame_bytes"
        )
    first = int(world.meta_get(counter_key(stream.name), 0))
    try:
        frames = _CountingFrames(
            world, stream.name, codec_set, frame_config, local_id=local_id, first_counter=first
        )
    except ConfigError as exc:  # the frame's id width against its message set's
        raise ConfigError(f"streams.{stream.name}.frame.{exc}") from exc
    replay = world.meta_get(replay_key(stream.name))
    if isinstance(replay, Mapping):
        frames.resume({int(k): int(v) for k, v in replay.items()})
    policies = {key: QueuePolicy(**policy) for key, policy in stream.queues.items()}
    policies = {**ALLOCATOR_QUEUE_POLICIES, **policies}  # a stream's own policies first
    policies.setdefault(DIGEST_KEY, DIGEST_QUEUE_POLICY)
    policies.setdefault(RESERVATION_KEY, RESERVATION_QUEUE_POLICY)
    return DataStream(
        stream.name,
        transport,
        frames,
        OutgoingQueues(policies),
        min_frame_interval_s=stream.min_frame_interval_s,
    )
