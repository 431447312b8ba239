"""The conformance properties of compact codecs, and the runner that checks them with hypothesis.

Each ``check_*`` function checks one property for one example and raises ``AssertionError`` with
a message naming the message, the property and the difference:

- :func:`check_round_trip` - ``decode(encode(v))`` equals ``v`` within each field's tolerance;
- :func:`check_fixed_point` - ``encode(decode(b)) == b`` for bytes ``b`` that decode;
- :func:`check_bit_size` - ``bit_size``, ``encode_bits``, the interpreted trace and the encoded
  length agree, within ``[min_bits, max_bits]`` (and ``max_bytes``);
- :func:`check_concatenation` - ``decode_many(encode_many(items))`` gives the items back;
- :func:`check_decode_errors` - decoding any bytes raises nothing but ``DecodeError``;
- :func:`check_rejects_invalid` - an invalid value raises ``EncodeError`` naming the broken field;
- :func:`check_differential` - the compiled path and the bitstring reference agree.

The runner: :func:`property_test` turns one property of one message into a hypothesis test,
:func:`check_random_frames` feeds seeded random frames to a decoder, and
:func:`check_message_set` runs everything over a set and returns :class:`~d2caf.codec.CheckResult` rows
(it prints nothing; ``d2caf spec check`` formats them).
"""

from __future__ import annotations

import random
import re
import traceback
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import hypothesis
from hypothesis import HealthCheck, given
from hypothesis import strategies as st
from hypothesis.reporting import with_reporter
from hypothesis.strategies import SearchStrategy

from d2caf.codec import CheckResult, load_codec_set
from d2caf.errors import CodecError, DecodeError, EncodeError, PluginError
from d2caf.numbers import is_finite
from d2caf.plugins import GROUPS, PluginRegistry
from d2caf.plugins import registry as default_plugins
from d2caf_codecs.compact.fields import (
    ArrayField,
    BoolField,
    BytesField,
    CustomField,
    EnumField,
    Field,
    GroupField,
    IntField,
    MessageField,
    RealField,
)
from d2caf_codecs.compact.message import CompactMessage, MessageSet
from d2caf_codecs.conformance import strategies

__all__ = [
    "PROPERTIES",
    "RANDOM_FRAMES",
    "CheckResult",
    "FrameStats",
    "check_bit_size",
    "check_concatenation",
    "check_decode_errors",
    "check_differential",
    "check_fixed_point",
    "check_message_set",
    "check_random_frames",
    "check_rejects_invalid",
    "check_round_trip",
    "compare_message",
    "kit_settings",
    "property_test",
    "registered_message_sets",
]

PROPERTIES: tuple[str, ...] = (
    "round_trip",
    "fixed_point",
    "bit_size",
    "concatenation",
    "decode_errors",
    "invalid_rejected",
    "differential",
)
"""The hypothesis properties, in the order they are run and reported."""

RANDOM_FRAMES = "random_frames"
"""The name of the seeded random-frame check (not hypothesis: plain ``random`` for speed)."""


# -- comparing a sent and a decoded message ------------------------------------------------------


def _slack(field: RealField, value: float) -> float:
    """Float noise allowed on top of the field's tolerance (relative to the largest magnitude)."""
    return 1e-9 * max(1.0, abs(value), abs(field.low), abs(field.high))


def _clamped(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _same(sent: Any, got: Any, where: str) -> str | None:
    if type(got) is not type(sent) or got != sent:
        return f"{where}: sent {sent!r}, got {got!r}"
    return None


def _diff_present(field: Field, sent: Any, got: Any, where: str) -> str | None:
    if isinstance(field, GroupField):
        return _diff_fields(field.members, sent, got, where)
    if isinstance(field, MessageField):
        return _diff_fields(field.fields, sent, got, where)
    if isinstance(field, ArrayField):
        if not isinstance(got, list):
            return f"{where}: sent a list, got {got!r}"
        if len(got) != len(sent):
            return f"{where}: sent {len(sent)} items, got {len(got)}"
        for index, (one, other) in enumerate(zip(sent, got, strict=True)):
            diff = _diff_present(field.items, one, other, f"{where}[{index}]")
            if diff is not None:
                return diff
        return None
    if isinstance(field, IntField):
        want = int(sent)
        if field.clamp:
            want = min(max(want, field.low), field.high)
        if type(got) is not int or got != want:
            return f"{where}: sent {sent!r}, expected {want!r}, got {got!r}"
        return None
    if isinstance(field, RealField):
        return _diff_real(field, sent, got, where)
    if isinstance(field, CustomField):
        return _diff_custom(field, sent, got, where)
    if isinstance(field, EnumField | BoolField | BytesField):
        return _same(bytes(sent) if isinstance(sent, bytearray) else sent, got, where)
    return _same(sent, got, where)


def _diff_real(field: RealField, sent: Any, got: Any, where: str) -> str | None:
    want = float(sent)
    if field.clamp:
        want = _clamped(want, field.low, field.high)
    if not isinstance(got, float) or not is_finite(got):
        return f"{where}: sent {sent!r}, got {got!r} (not a finite float)"
    slack = _slack(field, want)
    if field.rounding == "floor":
        # floor: the decoded value is at most one step below the sent one, never above it
        if not want - field.resolution - slack <= got <= want + slack:
            return f"{where}: sent {sent!r}, got {got!r} (floor rounding, step {field.resolution})"
        return None
    tolerance = field.resolution / 2
    if abs(got - want) > tolerance + slack:
        expected = f"expected {want!r} " if want != sent else ""
        return f"{where}: sent {sent!r}, {expected}got {got!r}, off by more than {tolerance!r}"
    return None


def _diff_custom(field: CustomField, sent: Any, got: Any, where: str) -> str | None:
    want = sent
    bounds = strategies.custom_bounds(field)
    if field.clamp and _is_number(sent):
        low, high = field.codec.min_value, field.codec.max_value
        if low is not None and sent < low:
            want = low
        if high is not None and sent > high:
            want = high
    if not (_is_number(want) and _is_number(got)):
        return None if got == want else f"{where}: sent {sent!r}, got {got!r} (codec {field.key})"
    tolerance = field.codec.tolerance(want)
    scale = max(1.0, abs(want), *(abs(b) for b in bounds or ()))
    if not is_finite(got) or abs(got - want) > tolerance + 1e-9 * scale:
        return (
            f"{where}: sent {sent!r}, got {got!r}, off by more than the codec's tolerance "
            f"{tolerance!r} (codec {field.key})"
        )
    return None


def _diff_fields(fields: Sequence[Field], sent: Any, got: Any, where: str) -> str | None:
    label = where or "the message"
    if not isinstance(got, dict):
        return f"{label}: decoded {got!r}, not a dict"
    leaves = strategies.flat_fields(fields)
    keys = {leaf.name for leaf in leaves}
    if set(got) != keys:
        return f"{label}: decoded keys {sorted(got)}, expected {sorted(keys)}"
    for leaf in leaves:
        path = f"{where}.{leaf.name}" if where else leaf.name
        one, other = sent.get(leaf.name), got[leaf.name]
        if one is None or other is None:
            if one is not other:
                return f"{path}: sent {one!r}, got {other!r}"
            continue
        diff = _diff_present(leaf, one, other, path)
        if diff is not None:
            return diff
    return None


def compare_message(message: CompactMessage, sent: Mapping[str, Any], got: Any) -> str | None:
    """The first difference between a sent and a decoded value beyond tolerance, or None.

    Tolerances: reals ``resolution/2`` (``resolution`` below for floor rounding) plus float
    noise, compared with the clamped value for clamp fields; custom codecs
    ``codec.tolerance(value)``; integers, enums, booleans, bytes and strings exactly; an absent
    optional must come back as None.
    """
    return _diff_fields(message.fields, sent, got, "")


# -- the properties -------------------------------------------------------------------------------


def _short(value: Any, limit: int = 400) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _encode_valid(message: CompactMessage, value: Mapping[str, Any], prop: str) -> bytes:
    try:
        return message.encode(value)
    except CodecError as exc:
        raise AssertionError(f"{message.key}: {prop}: a valid value is refused: {exc}") from exc
    except Exception as exc:
        raise AssertionError(
            f"{message.key}: {prop}: encode raised {type(exc).__name__}: {exc}"
        ) from exc


def check_round_trip(message: CompactMessage, value: Mapping[str, Any]) -> None:
    """``decode(encode(value))`` equals ``value`` within tolerance (see :func:`compare_message`)."""
    data = _encode_valid(message, value, "round trip")
    try:
        got = message.decode(data)
    except Exception as exc:
        raise AssertionError(
            f"{message.key}: round trip: encode gave {data.hex()}, and decoding it raised "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    diff = compare_message(message, value, got)
    if diff is not None:
        raise AssertionError(f"{message.key}: round trip: {diff} (bytes {data.hex()})")


def check_fixed_point(message: CompactMessage, data: bytes) -> bool:
    """If ``data`` decodes, it re-encodes to the same bytes. Returns whether it decoded."""
    try:
        value = message.decode(data)
    except DecodeError:
        return False
    except Exception as exc:
        raise AssertionError(
            f"{message.key}: decoding {data.hex()} raised {type(exc).__name__}: {exc}, "
            "not DecodeError"
        ) from exc
    try:
        again = message.encode(value)
    except Exception as exc:
        raise AssertionError(
            f"{message.key}: fixed point: {data.hex()} decodes to {_short(value)}, which does not "
            f"encode: {type(exc).__name__}: {exc}"
        ) from exc
    if again != data:
        raise AssertionError(
            f"{message.key}: fixed point: {data.hex()} decodes to {_short(value)}, which encodes "
            f"to {again.hex()}"
        )
    return True


def check_bit_size(message: CompactMessage, value: Mapping[str, Any]) -> None:
    """``bit_size``, ``encode_bits``, the trace and ``encode`` agree on the size of ``value``."""
    try:
        size = message.bit_size(value)
        acc, nbits = message.encode_bits(value)
        traced = sum(width for _, _, width in message.trace(value))
    except CodecError as exc:
        raise AssertionError(f"{message.key}: bit size: a valid value is refused: {exc}") from exc
    data = _encode_valid(message, value, "bit size")
    problems = []
    if not size == nbits == traced:
        problems.append(f"bit_size {size}, encode_bits {nbits} and the trace {traced} differ")
    if not message.min_bits <= nbits <= message.max_bits:
        problems.append(
            f"{nbits} bits is outside min_bits..max_bits {message.min_bits}..{message.max_bits}"
        )
    if not 0 <= acc < (1 << nbits):
        problems.append(
            f"encode_bits gave a code of {acc.bit_length()} bits for a width of {nbits}"
        )
    if len(data) != (nbits + 7) // 8:
        problems.append(f"encode gave {len(data)} bytes for {nbits} bits")
    if message.max_bytes is not None and len(data) > message.max_bytes:
        problems.append(f"encode gave {len(data)} bytes, more than max_bytes {message.max_bytes}")
    if problems:
        raise AssertionError(f"{message.key}: bit size: {'; '.join(problems)}")


def check_concatenation(
    message_set: MessageSet, items: Sequence[tuple[str, Mapping[str, Any]]]
) -> None:
    """``decode_many(encode_many(items))`` has the same keys and values (within tolerance)."""
    try:
        data = message_set.encode_many(items)
        total = sum(message_set[key].bit_size(value) for key, value in items)
    except CodecError as exc:
        raise AssertionError(
            f"{message_set.name}: concatenation: valid values are refused: {exc}"
        ) from exc
    where = f"{message_set.name}: concatenation of {[key for key, _ in items]}"
    if len(data) != (total + 7) // 8:
        raise AssertionError(f"{where}: {len(data)} bytes for {total} bits")
    try:
        got = message_set.decode_many(data)
    except Exception as exc:
        raise AssertionError(
            f"{where}: decode_many({data.hex()}) raised {type(exc).__name__}: {exc}"
        ) from exc
    if [key for key, _ in got] != [message_set[key].key for key, _ in items]:
        raise AssertionError(
            f"{where}: decoded keys {[key for key, _ in got]} (bytes {data.hex()})"
        )
    for index, ((key, sent), (_, back)) in enumerate(zip(items, got, strict=True)):
        diff = compare_message(message_set[key], sent, back)
        if diff is not None:
            raise AssertionError(f"{where}: message {index} ({key}): {diff} (bytes {data.hex()})")


def check_decode_errors(
    message: CompactMessage, data: bytes, message_set: MessageSet | None = None
) -> None:
    """Decoding ``data`` (``decode``; with a set also ``decode_any``, ``decode_many``) raises
    nothing but ``DecodeError``."""
    calls: list[tuple[str, Callable[[bytes], Any]]] = [("decode", message.decode)]
    if message_set is not None:
        calls += [("decode_any", message_set.decode_any), ("decode_many", message_set.decode_many)]
    for label, call in calls:
        try:
            call(data)
        except DecodeError:
            continue
        except Exception as exc:
            raise AssertionError(
                f"{message.key}: {label}({data.hex()}) raised {type(exc).__name__}: {exc}, "
                "not DecodeError"
            ) from exc


def _names(path: str, text: str) -> bool:
    """Whether ``text`` names ``path`` (as a whole path, not the tail or head of another name)."""
    return re.search(rf"(?<![\w.\]]){re.escape(path)}(?![\w\[])", text) is not None


def check_rejects_invalid(message: CompactMessage, value: Any, path: str) -> None:
    """``encode`` and ``encode_reference`` raise ``EncodeError`` naming ``path``."""
    calls: list[tuple[str, Callable[[Any], bytes]]] = [
        ("encode", message.encode),
        ("encode_reference", message.encode_reference),
    ]
    for label, call in calls:
        try:
            call(value)
        except EncodeError as exc:
            if not _names(path, str(exc)):
                raise AssertionError(
                    f"{message.key}: {label} refused a value broken at {path!r}, but the error "
                    f"does not name it: {exc}"
                ) from exc
            continue
        except Exception as exc:
            raise AssertionError(
                f"{message.key}: {label} of a value broken at {path!r} raised "
                f"{type(exc).__name__}: {exc}, not EncodeError"
            ) from exc
        raise AssertionError(
            f"{message.key}: {label} accepted a value broken at {path!r}: {_short(value)}"
        )


def _outcome(call: Callable[[bytes], Any], data: bytes) -> tuple[str, Any]:
    try:
        return "value", call(data)
    except DecodeError:
        return "DecodeError", None
    except Exception as exc:
        return type(exc).__name__, str(exc)


def check_differential(
    message: CompactMessage, value: Mapping[str, Any], data: bytes | None = None
) -> None:
    """``encode(value) == encode_reference(value)``; ``decode`` and ``decode_reference`` agree on
    that encoding and on ``data`` (same value, or both ``DecodeError``)."""
    fast = _encode_valid(message, value, "differential")
    try:
        slow = message.encode_reference(value)
    except Exception as exc:
        raise AssertionError(
            f"{message.key}: differential: encode gave {fast.hex()}, encode_reference raised "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    if fast != slow:
        raise AssertionError(
            f"{message.key}: differential: encode gave {fast.hex()}, encode_reference {slow.hex()}"
        )
    for frame in (fast, data):
        if frame is None:
            continue
        compiled, reference = (
            _outcome(message.decode, frame),
            _outcome(message.decode_reference, frame),
        )
        if compiled != reference:
            raise AssertionError(
                f"{message.key}: differential: decoding {frame.hex()}: decode gave "
                f"{_short(compiled)}, decode_reference {_short(reference)}"
            )


# -- the runner ---------------------------------------------------------------------------------------

_SLOW_CHECKS = frozenset(
    {HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example}
)


def kit_settings(base: hypothesis.settings | None = None, **changes: Any) -> hypothesis.settings:
    """``base`` (default: the current profile) with the size health checks suppressed.

    Large specs (kilobytes of bytes or long arrays) make big examples on purpose.
    """
    parent = base if base is not None else hypothesis.settings.default
    if parent is None:  # pragma: no cover - hypothesis always has a default profile
        parent = hypothesis.settings()
    suppress = sorted(
        set(parent.suppress_health_check) | _SLOW_CHECKS, key=lambda check: check.name
    )
    return hypothesis.settings(parent, suppress_health_check=suppress, **changes)


def _case(
    message_set: MessageSet, message: CompactMessage, name: str
) -> tuple[SearchStrategy[Any], Callable[[Any], None]]:
    if name == "round_trip":
        return strategies.valid_values(message), lambda value: check_round_trip(message, value)
    if name == "fixed_point":

        def fixed_point(data: bytes) -> None:
            check_fixed_point(message, data)

        return strategies.frames(message), fixed_point
    if name == "bit_size":
        return strategies.valid_values(message), lambda value: check_bit_size(message, value)
    if name == "concatenation":
        return (
            strategies.concatenations(message_set, message),
            lambda items: check_concatenation(message_set, items),
        )
    if name == "decode_errors":
        return strategies.frames(message), lambda data: check_decode_errors(
            message, data, message_set
        )
    if name == "invalid_rejected":
        return strategies.invalid_values(message), lambda pair: check_rejects_invalid(
            message, *pair
        )
    if name == "differential":
        return (
            st.tuples(strategies.valid_values(message), strategies.frames(message)),
            lambda pair: check_differential(message, *pair),
        )
    raise ValueError(f"no conformance property {name!r}; known: {', '.join(PROPERTIES)}")


def property_test(
    message_set: MessageSet,
    message: CompactMessage,
    name: str,
    *,
    settings: hypothesis.settings | None = None,
    on_example: Callable[[], None] | None = None,
) -> Callable[[], None]:
    """A hypothesis test (call it without arguments) of property ``name`` for ``message``.

    ``settings`` default to :func:`kit_settings` of the current hypothesis profile, read now.
    ``on_example`` is called before each example is checked (to count them).
    """
    strategy, check = _case(message_set, message, name)

    def run(example: Any) -> None:
        if on_example is not None:
            on_example()
        check(example)

    run.__name__ = run.__qualname__ = f"{message.key}-{name}".replace(".", "_").replace("-", "__")
    test: Callable[[], None] = given(strategy)(run)
    return (settings if settings is not None else kit_settings())(test)


@dataclass(frozen=True)
class FrameStats:
    """What :func:`check_random_frames` fed a decoder: frames, and how many of them decoded."""

    frames: int
    decoded: int


def check_random_frames(
    message: CompactMessage,
    count: int = 100_000,
    *,
    seed: int | None = None,
    message_set: MessageSet | None = None,
) -> FrameStats:
    """Decode ``count`` seeded random frames: each must decode or raise ``DecodeError``, and
    those that decode must re-encode to the same bytes (the fixed point).

    Lengths are uniform in ``0..max_bytes + 2``; every other frame starts with the message's own
    header, so that its body is exercised. The seed defaults to one derived from the key; a
    failure names the seed and the frame. With ``message_set``, header frames also go through
    ``decode_any``.
    """
    if seed is None:
        seed = zlib.crc32(message.key.encode("utf-8"))
    rng = random.Random(seed)
    longest = strategies.max_frame_bytes(message)
    header_code, header_bits = message.header_code, message.header_bits
    decode = message.decode
    decode_any = message_set.decode_any if message_set is not None else None
    decoded = 0
    for index in range(count):
        size = rng.randint(0, longest)
        data = rng.randbytes(size)
        headed = index % 2 == 1 and 8 * size >= header_bits
        if headed:
            shift = 8 * size - header_bits
            value = (int.from_bytes(data, "big") & ((1 << shift) - 1)) | (header_code << shift)
            data = value.to_bytes(size, "big")
        where = f"{message.key}: random frame {index} (seed {seed}) {data.hex()}"
        try:
            got = decode(data)
        except DecodeError:
            continue
        except Exception as exc:
            raise AssertionError(
                f"{where}: decode raised {type(exc).__name__}: {exc}, not DecodeError"
            ) from exc
        decoded += 1
        try:
            again = message.encode(got)
        except Exception as exc:
            raise AssertionError(
                f"{where}: decodes to {_short(got)}, which does not encode: {type(exc).__name__}: {exc}"
            ) from exc
        if again != data:
            raise AssertionError(
                f"{where}: decodes to {_short(got)}, which encodes to {again.hex()}"
            )
        if decode_any is not None:
            try:
                key, other = decode_any(data)
            except Exception as exc:
                raise AssertionError(
                    f"{where}: decode_any raised {type(exc).__name__}: {exc}"
                ) from exc
            if key != message.key or other != got:
                raise AssertionError(
                    f"{where}: decode_any gave {key} {_short(other)}, decode {_short(got)}"
                )
    return FrameStats(count, decoded)


def _describe(exc: BaseException) -> str:
    return "".join(traceback.format_exception_only(exc)).strip()


def check_message_set(
    message_set: MessageSet,
    max_examples: int = 100,
    random_frames: int = 10_000,
    *,
    properties: Iterable[str] = PROPERTIES,
    messages: Iterable[str] | None = None,
    seed: int | None = None,
) -> list[CheckResult]:
    """Run every property on every message of ``message_set``; never prints.

    Each property runs as a hypothesis test with ``max_examples``, no deadline and no example
    database; then ``random_frames`` seeded random frames per message (0 skips them). ``messages``
    limits the run to some keys (``"Status"`` or ``"d2caf.Status"``). Returns one
    :class:`d2caf.codec.CheckResult` per message and property, in order: ``key`` (the message),
    ``prop`` (a name of :data:`PROPERTIES` or :data:`RANDOM_FRAMES`), ``passed``, ``examples``
    (hypothesis examples checked, shrinking included; or random frames) and ``failure`` (the
    first failure with hypothesis' falsifying example, or ``""``).
    """
    selected = message_set.messages
    if messages is not None:
        wanted = {message_set[name].key for name in messages}
        selected = [message for message in selected if message.key in wanted]
    names = list(properties)
    for name in names:
        if name not in PROPERTIES:
            raise ValueError(f"no conformance property {name!r}; known: {', '.join(PROPERTIES)}")
    settings = kit_settings(
        max_examples=max_examples,
        deadline=None,
        database=None,
        print_blob=False,
        report_multiple_bugs=False,
        phases=[phase for phase in hypothesis.Phase if phase is not hypothesis.Phase.explain],
    )
    results: list[CheckResult] = []
    for message in selected:
        for name in names:
            results.append(_run_one(message_set, message, name, settings))
        if random_frames > 0:
            try:
                stats = check_random_frames(
                    message, random_frames, seed=seed, message_set=message_set
                )
            except AssertionError as exc:
                results.append(
                    CheckResult(message.key, RANDOM_FRAMES, False, random_frames, _describe(exc))
                )
            else:
                results.append(CheckResult(message.key, RANDOM_FRAMES, True, stats.frames))
    return results


def _run_one(
    message_set: MessageSet, message: CompactMessage, name: str, settings: hypothesis.settings
) -> CheckResult:
    count = 0

    def counted() -> None:
        nonlocal count
        count += 1

    reported: list[object] = []
    try:
        test = property_test(message_set, message, name, settings=settings, on_example=counted)
        with with_reporter(reported.append):
            test()
    except Exception as exc:
        text = "\n".join([_describe(exc), *map(str, reported)])
        return CheckResult(message.key, name, False, count, text)
    return CheckResult(message.key, name, True, count)


def _missing_builtin(name: str, exc: PluginError) -> bool:
    """Whether a built-in message set is only not written yet (its module does not exist)."""
    target = GROUPS["codecs"].builtins.get(name)
    cause = exc.__cause__
    if target is None or not isinstance(cause, ModuleNotFoundError):
        return False
    return cause.name == target.partition(":")[0]


def registered_message_sets(plugins: PluginRegistry = default_plugins) -> dict[str, MessageSet]:
    """Every compact message set of the ``codecs`` plugin group, by name.

    A built-in set whose module does not exist (yet) is left out; any other loading error is
    raised. Sets that are not compact :class:`MessageSet` objects are left out.
    """
    found: dict[str, MessageSet] = {}
    for name in plugins.keys("codecs"):
        try:
            codec_set = load_codec_set(name, plugins)
        except PluginError as exc:
            if _missing_builtin(name, exc):
                continue
            raise
        if isinstance(codec_set, MessageSet):
            found[name] = codec_set
    return found
