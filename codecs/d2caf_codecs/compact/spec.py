"""Reading compact message specs (YAML) into the field model, with errors that name the place.

The format is documented in ``docs/spec-format.md``. Every problem raises :class:`SpecError`
whose message starts with ``<file>: <set>.<Message>.<field>:``.
"""

from __future__ import annotations

import ast
import math
import operator
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from d2caf.errors import PluginError, SpecError
from d2caf.plugins import PluginRegistry
from d2caf.plugins import registry as default_plugins
from d2caf.yamlfile import parse_yaml, read_yaml
from d2caf_codecs.compact.fields import (
    ArrayField,
    BoolField,
    BytesField,
    CustomField,
    EnumField,
    Field,
    FieldCodec,
    GroupField,
    IntField,
    MessageField,
    RealField,
    ScalarField,
    StringField,
)

__all__ = [
    "HeaderSpec",
    "MessageSpec",
    "SetSpec",
    "evaluate_number",
    "parse_spec",
    "read_spec_file",
]

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_FIELD_NAME = re.compile(r"^[a-z][a-z0-9_]*$")

_COMMON_KEYS = {"name", "kind", "optional", "description", "clamp", "byte_order", "bits"}
_KIND_KEYS: dict[str, set[str]] = {
    "uint": {"min", "max", "encoding"},
    "int": {"min", "max", "encoding"},
    "real": {"min", "max", "resolution", "encoding", "rounding"},
    "enum": {"values", "open"},
    "bool": set(),
    "bytes": {"length", "min_length", "max_length"},
    "string": {"length", "min_length", "max_length", "encoding", "padding"},
    "array": {"items", "length", "min_items", "max_items"},
    "message": {"message", "fields"},
    "group": {"fields", "order"},
    "custom": {"codec", "params"},
}

_OPERATORS: dict[type, Callable[..., Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
}


def _exact(number: int | float) -> Fraction | float:
    """A literal as an exact fraction (0.1 means 1/10), or the float itself if not finite."""
    if isinstance(number, int):
        return Fraction(number)
    return Fraction(repr(number)) if math.isfinite(number) else number


def evaluate_number(value: Any) -> Fraction | float:
    """A number, or arithmetic text such as ``"180/(2**23-1)"`` (``+ - * / **`` and brackets).

    The result is exact (a ``Fraction``) wherever the arithmetic is rational, so that a resolution
    of ``360/255`` scales values exactly as the legacy formula ``h * 255 / 360`` does; a float
    only where it cannot be (a fractional power).
    """
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is not a number")
    if isinstance(value, int | float):
        return _exact(value)
    if not isinstance(value, str):
        raise ValueError(f"{value!r} is not a number")
    try:
        tree = ast.parse(value.strip(), mode="eval")
    except SyntaxError:
        raise ValueError(f"{value!r} is not a number or arithmetic expression") from None

    def walk(node: ast.AST) -> Fraction | float:
        if isinstance(node, ast.Expression):
            return walk(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int | float):
            if isinstance(node.value, bool):
                raise ValueError(f"{value!r}: booleans are not numbers")
            return _exact(node.value)
        if isinstance(node, ast.BinOp) and type(node.op) in _OPERATORS:
            left, right = walk(node.left), walk(node.right)
            operand: Fraction | float | int = right
            if isinstance(node.op, ast.Pow):
                if abs(float(right)) > 64:
                    raise ValueError(f"{value!r}: exponent too large")
                if isinstance(right, Fraction) and right.denominator == 1:
                    operand = int(right)  # keeps powers exact
            result: Fraction | float = _OPERATORS[type(node.op)](left, operand)
            return result
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPERATORS:
            unary: Fraction | float = _OPERATORS[type(node.op)](walk(node.operand))
            return unary
        raise ValueError(f"{value!r}: only numbers and + - * / ** are allowed")

    try:
        number = walk(tree)
    except ZeroDivisionError:
        raise ValueError(f"{value!r} divides by zero") from None
    if isinstance(number, complex):
        raise ValueError(f"{value!r} is not a real number")
    if isinstance(number, float) and not math.isfinite(number):
        raise ValueError(f"{value!r} is not finite")
    return number


@dataclass
class HeaderSpec:
    """How messages of a set tell their type: a prefix code (default) or a fixed-width id."""

    kind: str = "prefix"
    bits: int = 0

    def canonical(self) -> dict[str, Any]:
        return (
            {"kind": self.kind, "bits": self.bits} if self.kind == "fixed" else {"kind": self.kind}
        )


@dataclass
class MessageSpec:
    name: str
    id: int | None
    fields: list[Field]
    max_bytes: int | None = None
    description: str = ""
    line: int | None = None


@dataclass
class SetSpec:
    name: str
    header: HeaderSpec
    messages: list[MessageSpec]
    description: str = ""
    source: str = "<spec>"
    extra: dict[str, Any] = field(default_factory=dict)


class _Loader:
    def __init__(self, source: str, plugins: PluginRegistry) -> None:
        self.source = source
        self.plugins = plugins
        self.set_name = "?"
        self.raw_messages: dict[str, Mapping[str, Any]] = {}
        self.resolving: list[str] = []

    def fail(self, where: str, reason: str) -> SpecError:
        place = f"{self.set_name}.{where}" if where else self.set_name
        return SpecError(f"{self.source}: {place}: {reason}")

    # -- numbers ------------------------------------------------------------------------------
    def number(self, where: str, spec: Mapping[str, Any], key: str, default: Any = None) -> Any:
        if key not in spec:
            if default is None:
                raise self.fail(where, f"{key}: missing")
            return default
        try:
            return evaluate_number(spec[key])
        except ValueError as exc:
            raise self.fail(where, f"{key}: {exc}") from None

    def integer(self, where: str, spec: Mapping[str, Any], key: str, default: Any = None) -> int:
        number = self.number(where, spec, key, default)
        if isinstance(number, Fraction) and number.denominator == 1:
            return int(number)
        if isinstance(number, int):
            return number
        raise self.fail(where, f"{key}: {float(number):g} is not a whole number")

    def choice(
        self, where: str, spec: Mapping[str, Any], key: str, options: tuple[str, ...]
    ) -> str:
        value = spec.get(key, options[0])
        if value not in options:
            raise self.fail(where, f"{key}: {value!r} is not one of {', '.join(options)}")
        return str(value)

    def flag(self, where: str, spec: Mapping[str, Any], key: str) -> bool:
        value = spec.get(key, False)
        if not isinstance(value, bool):
            raise self.fail(where, f"{key}: {value!r} is not true or false")
        return value

    # -- fields -------------------------------------------------------------------------------
    def field(self, where: str, spec: Any, *, named: bool = True) -> Field:
        if not isinstance(spec, Mapping):
            raise self.fail(where, f"a field must be a mapping, got {spec!r}")
        name = spec.get("name", "item" if not named else None)
        if named:
            if name is None:
                raise self.fail(where, "name: missing")
            if not isinstance(name, str) or not _FIELD_NAME.match(name):
                raise self.fail(where, f"name: {name!r} is not a snake_case identifier")
            where = f"{where.rsplit('.', 1)[0]}.{name}" if "." in where else name
        elif "name" in spec:
            raise self.fail(where, "name: array items have no name")
        kind = spec.get("kind")
        if kind not in _KIND_KEYS:
            raise self.fail(where, f"kind: {kind!r} is not one of {', '.join(_KIND_KEYS)}")
        unknown = set(spec) - _COMMON_KEYS - _KIND_KEYS[kind]
        if unknown:
            raise self.fail(
                where, f"unknown key(s) {', '.join(sorted(map(str, unknown)))} for kind {kind}"
            )
        common = {
            "optional": self.flag(where, spec, "optional"),
            "description": str(spec.get("description", "")),
        }
        built: Field = getattr(self, f"_kind_{kind}")(where, str(name), spec, common)
        if "byte_order" in spec:
            byte_order = self.choice(where, spec, "byte_order", ("big", "little"))
            if not isinstance(built, ScalarField) or built.width % 8:
                raise self.fail(
                    where, "byte_order: only fixed-width fields of whole bytes have one"
                )
            built._set_byte_order(byte_order)
        if "bits" in spec and kind not in ("uint", "int", "real", "enum"):
            raise self.fail(where, f"bits: kind {kind} has no width to set")
        if "clamp" in spec and not hasattr(built, "clamp"):
            raise self.fail(where, f"clamp: kind {kind} has no range to clamp to")
        return built

    def _bits(self, where: str, spec: Mapping[str, Any], need: int) -> int | None:
        if "bits" not in spec:
            return None
        bits = self.integer(where, spec, "bits")
        if bits < need:
            raise self.fail(where, f"bits: {bits} is fewer than the {need} the range needs")
        if bits > 64:
            raise self.fail(where, f"bits: {bits} is more than 64")
        return bits

    def _int_common(
        self,
        where: str,
        name: str,
        spec: Mapping[str, Any],
        common: dict[str, Any],
        default_min: int | None,
    ) -> Field:
        encoding = self.choice(where, spec, "encoding", ("offset", "twos_complement"))
        low = self.integer(where, spec, "min", default_min)
        high = self.integer(where, spec, "max")
        if high < low:
            raise self.fail(where, f"max {high} is below min {low}")
        probe = IntField(name, low, high, encoding=encoding)
        bits = self._bits(where, spec, probe.required_bits)
        if (bits or probe.required_bits) > 64:
            raise self.fail(where, "the range needs more than 64 bits")
        return IntField(
            name,
            low,
            high,
            encoding=encoding,
            bits=bits,
            clamp=self.flag(where, spec, "clamp"),
            **common,
        )

    def _kind_uint(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        built = self._int_common(where, name, spec, common, 0)
        if isinstance(built, IntField) and built.low < 0:
            raise self.fail(where, f"min: {built.low} is negative for a uint")
        return built

    def _kind_int(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        return self._int_common(where, name, spec, common, None)

    def _kind_real(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        low = self.number(where, spec, "min")
        high = self.number(where, spec, "max")
        resolution = self.number(where, spec, "resolution")
        if resolution <= 0:
            raise self.fail(where, f"resolution: {float(resolution):g} is not positive")
        if high < low:
            raise self.fail(where, f"max {float(high):g} is below min {float(low):g}")
        encoding = self.choice(where, spec, "encoding", ("offset", "twos_complement"))
        rounding = self.choice(where, spec, "rounding", ("nearest", "floor"))
        if (high - low) / resolution > 2**62:
            raise self.fail(where, "the range needs more than 62 bits at this resolution")
        probe = RealField(name, low, high, resolution, encoding=encoding)
        bits = self._bits(where, spec, probe.required_bits)
        return RealField(
            name,
            low,
            high,
            resolution,
            encoding=encoding,
            rounding=rounding,
            bits=bits,
            clamp=self.flag(where, spec, "clamp"),
            **common,
        )

    def _kind_enum(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        raw = spec.get("values")
        values: dict[str, int] = {}
        if isinstance(raw, list) and raw:
            for code, label in enumerate(raw):
                values[str(label)] = code
        elif isinstance(raw, Mapping) and raw:
            for label, code in raw.items():
                if not isinstance(code, int) or isinstance(code, bool) or code < 0:
                    raise self.fail(
                        where, f"values: code {code!r} of {label!r} is not a whole number >= 0"
                    )
                values[str(label)] = code
        else:
            raise self.fail(where, "values: a non-empty list of names, or a mapping name -> code")
        if len(set(values.values())) != len(values) or len(values) != len(raw):
            raise self.fail(where, "values: names and codes must be unique")
        for label in values:
            if not _NAME.match(label):
                raise self.fail(where, f"values: {label!r} is not an identifier")
        probe = EnumField(name, values)
        bits = self._bits(where, spec, probe.required_bits)
        return EnumField(
            name, values, bits=bits, open_codes=self.flag(where, spec, "open"), **common
        )

    def _kind_bool(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        return BoolField(name, **common)

    def _lengths(
        self,
        where: str,
        spec: Mapping[str, Any],
        fixed_key: str,
        low_key: str,
        high_key: str,
        ceiling: int,
    ) -> tuple[int, int]:
        if fixed_key in spec:
            if low_key in spec or high_key in spec:
                raise self.fail(
                    where, f"{fixed_key}: give {fixed_key} or {low_key}/{high_key}, not both"
                )
            low = high = self.integer(where, spec, fixed_key)
        else:
            high = self.integer(where, spec, high_key)
            low = self.integer(where, spec, low_key, 0)
        if not 0 <= low <= high:
            raise self.fail(where, f"{low_key} {low} and {high_key} {high} are not 0 <= min <= max")
        if high > ceiling:
            raise self.fail(where, f"{high_key}: {high} is more than {ceiling}")
        return low, high

    def _kind_bytes(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        low, high = self._lengths(where, spec, "length", "min_length", "max_length", 4096)
        return BytesField(name, low, high, **common)

    def _kind_string(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        low, high = self._lengths(where, spec, "length", "min_length", "max_length", 4096)
        encoding = self.choice(where, spec, "encoding", ("utf-8", "ascii", "latin-1"))
        padding = self.choice(where, spec, "padding", ("none", "nul"))
        if padding == "nul" and "length" not in spec:
            raise self.fail(where, "padding: nul needs a fixed length")
        return StringField(
            name,
            low,
            high,
            encoding=encoding,
            nul_padded=padding == "nul",
            **common,
        )

    def _kind_array(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        low, high = self._lengths(where, spec, "length", "min_items", "max_items", 1024)
        if "items" not in spec:
            raise self.fail(where, "items: missing")
        items = self.field(f"{where}[]", spec["items"], named=False)
        if items.optional:
            raise self.fail(where, "items: array items cannot be optional")
        return ArrayField(name, items, low, high, **common)

    def _kind_message(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        if ("message" in spec) == ("fields" in spec):
            raise self.fail(where, "give either message (a message name) or fields (inline)")
        if "fields" in spec:
            return MessageField(
                name, f"{name} (inline)", self.fields(where, spec["fields"]), **common
            )
        target = spec["message"]
        if target not in self.raw_messages:
            raise self.fail(where, f"message: {target!r} is not a message of this set")
        if target in self.resolving:
            chain = " -> ".join([*self.resolving, str(target)])
            raise self.fail(where, f"message: {chain} nests a message in itself")
        self.resolving.append(str(target))
        try:
            members = self.fields(str(target), self.raw_messages[target].get("fields"))
        finally:
            self.resolving.pop()
        return MessageField(name, str(target), members, **common)

    def _kind_group(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        if common["optional"]:
            raise self.fail(where, "optional: a group cannot be optional")
        members = self.fields(where, spec.get("fields"))
        for member in members:
            if not isinstance(member, ScalarField) or member.optional:
                raise self.fail(
                    f"{where}.{member.name}", "group members must be fixed-width and required"
                )
            if isinstance(member, GroupField):
                raise self.fail(f"{where}.{member.name}", "a group cannot hold a group")
        order = self.choice(where, spec, "order", ("msb_first", "lsb_first"))
        return GroupField(
            name, [m for m in members if isinstance(m, ScalarField)], order=order, **common
        )

    def _kind_custom(
        self, where: str, name: str, spec: Mapping[str, Any], common: dict[str, Any]
    ) -> Field:
        key = spec.get("codec")
        if not isinstance(key, str):
            raise self.fail(where, "codec: missing (the key of a registered field codec)")
        try:
            codec_class = self.plugins.load("field_codecs", key)
        except PluginError as exc:
            raise self.fail(where, f"codec: {exc}") from None
        params = spec.get("params", {})
        if not isinstance(params, Mapping):
            raise self.fail(where, f"params: {params!r} is not a mapping")
        try:
            codec = codec_class(**params)
        except (TypeError, ValueError) as exc:
            raise self.fail(where, f"params: {exc}") from None
        if not isinstance(codec, FieldCodec):
            raise self.fail(where, f"codec: {key!r} is not a FieldCodec")
        if not isinstance(codec.bits, int) or not 1 <= codec.bits <= 64:
            raise self.fail(where, f"codec: {key!r} reports {codec.bits!r} bits, not 1..64")
        return CustomField(name, key, codec, clamp=self.flag(where, spec, "clamp"), **common)

    def fields(self, where: str, specs: Any) -> list[Field]:
        if not isinstance(specs, list):
            raise self.fail(where, "fields: a list of fields is required")
        built: list[Field] = []
        keys: set[str] = set()
        for index, spec in enumerate(specs):
            label = spec.get("name") if isinstance(spec, Mapping) else None
            member = self.field(f"{where}.{label or f'fields[{index}]'}", spec)
            for key in member.value_keys():
                if key in keys:
                    raise self.fail(f"{where}.{key}", "the name is used twice")
                keys.add(key)
            built.append(member)
        return built

    # -- the set --------------------------------------------------------------------------------
    def header(self, raw: Any) -> HeaderSpec:
        if raw is None or raw == "prefix" or raw == {"kind": "prefix"}:
            return HeaderSpec()
        if isinstance(raw, Mapping) and raw.get("kind") == "fixed":
            bits = raw.get("bits")
            if not isinstance(bits, int) or not 1 <= bits <= 32:
                raise self.fail("header", f"bits: {bits!r} is not 1..32")
            return HeaderSpec("fixed", bits)
        raise self.fail("header", f"{raw!r} is not 'prefix' or {{kind: fixed, bits: N}}")

    def load(self, document: Any) -> SetSpec:
        if not isinstance(document, Mapping):
            raise SpecError(f"{self.source}: the spec must be a mapping with set and messages")
        unknown = set(document) - {"set", "description", "header", "max_bytes", "messages"}
        if unknown:
            raise SpecError(
                f"{self.source}: unknown top-level key(s) {', '.join(sorted(map(str, unknown)))}"
            )
        name = document.get("set")
        if not isinstance(name, str) or not re.match(r"^[a-z][a-z0-9_]*$", name):
            raise SpecError(f"{self.source}: set: {name!r} is not a lower-case identifier")
        self.set_name = name
        header = self.header(document.get("header"))
        default_max = document.get("max_bytes")
        raw_messages = document.get("messages")
        if not isinstance(raw_messages, list) or not raw_messages:
            raise self.fail("", "messages: a non-empty list is required")
        for index, raw in enumerate(raw_messages):
            if not isinstance(raw, Mapping):
                raise self.fail(f"messages[{index}]", "a message must be a mapping")
            label = raw.get("name")
            if not isinstance(label, str) or not _NAME.match(label):
                raise self.fail(f"messages[{index}]", f"name: {label!r} is not an identifier")
            if label in self.raw_messages:
                raise self.fail(label, "two messages have this name")
            unknown = set(raw) - {"name", "id", "max_bytes", "description", "fields"}
            if unknown:
                raise self.fail(label, f"unknown key(s) {', '.join(sorted(map(str, unknown)))}")
            self.raw_messages[label] = raw
        messages: list[MessageSpec] = []
        ids: dict[int, str] = {}
        for label, raw in self.raw_messages.items():
            self.resolving = [label]
            members = self.fields(label, raw.get("fields"))
            for member in members:
                member.set_path("")
            message_id = raw.get("id")
            if message_id is not None:
                if not isinstance(message_id, int) or isinstance(message_id, bool):
                    raise self.fail(label, f"id: {message_id!r} is not a whole number")
                self._check_id(label, header, message_id)
                if message_id in ids:
                    raise self.fail(label, f"id: {message_id} is used by {ids[message_id]} too")
                ids[message_id] = label
            max_bytes = raw.get("max_bytes", default_max)
            if max_bytes is not None and (not isinstance(max_bytes, int) or max_bytes <= 0):
                raise self.fail(label, f"max_bytes: {max_bytes!r} is not a positive whole number")
            messages.append(
                MessageSpec(label, message_id, members, max_bytes, str(raw.get("description", "")))
            )
        if not ids:
            raise self.fail("", "no message has an id, so none can be sent")
        return SetSpec(name, header, messages, str(document.get("description", "")), self.source)

    def _check_id(self, label: str, header: HeaderSpec, message_id: int) -> None:
        if header.kind == "fixed":
            if not 0 <= message_id < (1 << header.bits):
                raise self.fail(
                    label, f"id: {message_id} does not fit the {header.bits}-bit header"
                )
        elif not 1 <= message_id <= PREFIX_MAX_ID:
            raise self.fail(
                label, f"id: {message_id} is not 1..{PREFIX_MAX_ID} (0 is kept for padding)"
            )


PREFIX_MAX_ID = 15 + 1024 + 65536


def parse_spec(
    text: str, source: str = "<spec>", plugins: PluginRegistry = default_plugins
) -> SetSpec:
    """Read a spec from YAML text."""
    document = parse_yaml(text, source, SpecError)
    return _Loader(source, plugins).load(document)


def read_spec_file(path: str | Path, plugins: PluginRegistry = default_plugins) -> SetSpec:
    """Read a spec file; errors name the file."""
    return _Loader(str(path), plugins).load(read_yaml(path, SpecError))
