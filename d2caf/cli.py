"""The ``d2caf`` command line.

``d2caf spec list | show MESSAGE [--bits] | check FILE``, ``d2caf encode MESSAGE JSON``,
``d2caf decode MESSAGE HEX``, ``d2caf rpc METHOD [JSON]`` (the operator interface of a running
instance) and ``d2caf keys NAME`` (CURVE key pairs for it). ``--spec FILE`` adds the messages of
an external spec. Errors print one line naming the field and value and exit non-zero; no
traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table

from d2caf import __version__
from d2caf.codec import Codec, CodecRegistry, CodecSet, load_spec_file, spec_format
from d2caf.errors import D2cafError

__all__ = ["main"]

EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_CHECK_FAILED = 3


class CliError(D2cafError):
    """A problem with the command line itself (a missing file, bad JSON or hex)."""


def _registry(spec_files: Sequence[str]) -> CodecRegistry:
    registry = CodecRegistry.from_plugins()
    for path in spec_files:
        registry.register_set(load_spec_file(path))
    return registry


def _codec(registry: CodecRegistry, name: str) -> Codec:
    return registry.find_codec(name)


def _console() -> Console:
    probe = Console()
    # Pipes and CI logs get a wide fixed width so that tables do not wrap mid-word.
    width = probe.width if probe.is_terminal else 140
    return Console(highlight=False, soft_wrap=False, width=max(100, width))


def _size(bits: int) -> str:
    return f"{bits} b"


def cmd_spec_list(args: argparse.Namespace) -> int:
    registry = _registry(args.spec)
    console = _console()
    for codec_set in sorted(registry.sets().values(), key=lambda s: s.name):
        console.print(_set_table(codec_set))
    return 0


def _set_table(codec_set: CodecSet) -> Table:
    table = Table(
        title=f"message set {codec_set.name} (fingerprint {codec_set.fingerprint[:16]})",
        box=box.SIMPLE_HEAD,
        title_justify="left",
    )
    for column in ("message", "bits", "bytes", "budget", "fingerprint"):
        table.add_column(
            column, justify="left" if column in ("message", "fingerprint") else "right"
        )
    for key, codec in sorted(codec_set.codecs.items(), key=lambda kv: kv[1].min_bits):
        low, high = codec.min_bits, codec.max_bits
        bits = f"{low}" if low == high else f"{low}..{high}"
        size = f"{(low + 7) // 8}" if low == high else f"{(low + 7) // 8}..{(high + 7) // 8}"
        budget = getattr(codec, "max_bytes", None)
        table.add_row(
            key, bits, size, "-" if budget is None else str(budget), codec.fingerprint[:16]
        )
    return table


def cmd_spec_show(args: argparse.Namespace) -> int:
    registry = _registry(args.spec)
    codec = _codec(registry, args.message)
    console = _console()
    low, high = codec.min_bits, codec.max_bits
    size = f"{low}" if low == high else f"{low}..{high}"
    console.print(
        f"[bold]{codec.key}[/bold]: {size} bits ({(low + 7) // 8}..{(high + 7) // 8} bytes)"
    )
    if codec.description:
        console.print(codec.description)
    console.print(f"fingerprint {codec.fingerprint}")
    table = Table(box=box.SIMPLE_HEAD)
    for column in ("field", "kind", "domain", "bits", "description"):
        table.add_column(column, justify="right" if column == "bits" else "left")
    for row in codec.field_info():
        bits = (
            f"{row.min_bits}" if row.min_bits == row.max_bits else f"{row.min_bits}..{row.max_bits}"
        )
        table.add_row(row.path, row.kind, row.domain, bits, row.description)
    console.print(table)
    if args.bits:
        example = codec.example()
        spans = codec.bit_layout(example)
        layout = Table(
            title="bit layout of an example value (bitstring reference packer)",
            box=box.SIMPLE_HEAD,
            title_justify="left",
        )
        for column in ("bits", "width", "field", "code"):
            layout.add_column(column, justify="right" if column in ("bits", "width") else "left")
        for span in spans:
            end = span.offset + span.width - 1
            layout.add_row(f"{span.offset}..{end}", str(span.width), span.path, span.bits)
        console.print(layout)
        encoded = codec.encode(example)
        stream = "".join(span.bits for span in spans)
        stream += "0" * (-len(stream) % 8)
        console.print("bytes: " + " ".join(stream[i : i + 8] for i in range(0, len(stream), 8)))
        console.print(f"hex:   {encoded.hex()}")
        console.print(f"example: {json.dumps(codec.to_json(example))}")
    return 0


def cmd_spec_check(args: argparse.Namespace) -> int:
    path = Path(args.file)
    codec_set = load_spec_file(path)
    results = spec_format().check(codec_set, max_examples=args.examples, random_frames=args.frames)
    console = _console()
    table = Table(
        title=f"conformance of {path} ({len(codec_set.codecs)} messages)",
        box=box.SIMPLE_HEAD,
        title_justify="left",
    )
    for column in ("message", "property", "result", "examples"):
        table.add_column(column, justify="right" if column == "examples" else "left")
    failures = [result for result in results if not result.passed]
    for result in results:
        table.add_row(
            result.key,
            result.prop,
            "ok" if result.passed else "[red]FAILED[/red]",
            str(result.examples),
        )
    console.print(table)
    for result in failures:
        console.print(f"[red]{result.key} {result.prop}:[/red] {result.failure}")
    console.print(f"{len(results) - len(failures)} passed, {len(failures)} failed")
    return EXIT_CHECK_FAILED if failures else 0


def _read_argument(text: str) -> str:
    """An argument, ``-`` for standard input, or ``@FILE`` for a file's text."""
    if text == "-":
        return sys.stdin.read()
    if text.startswith("@"):
        try:
            return Path(text[1:]).read_text(encoding="utf-8")
        except OSError as exc:
            raise CliError(f"{text[1:]}: cannot read: {exc.strerror}") from None
    return text


def cmd_encode(args: argparse.Namespace) -> int:
    registry = _registry(args.spec)
    codec = _codec(registry, args.message)
    try:
        document = json.loads(_read_argument(args.json))
    except json.JSONDecodeError as exc:
        raise CliError(f"JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    data = codec.encode(codec.from_json(document))
    print(data.hex())
    return 0


def cmd_decode(args: argparse.Namespace) -> int:
    registry = _registry(args.spec)
    codec = _codec(registry, args.message)
    text = "".join(_read_argument(args.hex).split())
    if text.lower().startswith("0x"):
        text = text[2:]
    try:
        data = bytes.fromhex(text)
    except ValueError:
        raise CliError(f"{args.hex!r} is not hex text") from None
    message = codec.decode(data)
    print(json.dumps(codec.to_json(message), indent=None if args.compact else 2))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from d2caf.app import Application
    from d2caf.config import load_config
    from d2caf.runtime.runner import run

    app = Application.build(load_config(args.config))
    run(app, duration_s=args.duration)
    return 0


def cmd_squad(args: argparse.Namespace) -> int:
    from d2caf.plugins import registry

    run_squad = registry.load("simulators", "squad")
    return int(
        run_squad(
            args.scenario,
            time_scale=args.time_scale,
            duration_s=args.duration,
            report_path=args.report,
            workdir=args.workdir,
            restart=args.restart,
            netns=args.netns,
            **({"faults": args.fault} if args.fault else {}),
        )
    )


def cmd_topside(args: argparse.Namespace) -> int:
    from d2caf.topside import run_topside

    # the JSON-RPC server, when the configuration has an rpc section, is run by the runner
    return run_topside(args.config, port=args.port, duration_s=args.duration)


def cmd_sim(args: argparse.Namespace) -> int:
    from d2caf.plugins import registry

    simulate = registry.load("simulators", args.simulator)
    report = simulate(
        args.scenario,
        seed=args.seed,
        allocator=args.allocator,
        report_path=args.report,
        plot_path=args.plot,
        duration_s=args.duration,
        quiet=args.quiet,
        pace=args.pace,
        topside=args.topside,
        port=args.port,
        **({"faults": args.fault} if args.fault else {}),
    )
    return 0 if report.get("mission_complete_s") is not None or args.duration else EXIT_ERROR


def cmd_sweep(args: argparse.Namespace) -> int:
    from d2caf.plugins import registry

    sweep = registry.load("sweeps", args.sweeper)
    return int(
        sweep(
            args.sweep,
            scheduler=args.scheduler,
            workers=args.workers,
            out_dir=args.out,
            resume=args.resume,
            rerun_id=args.rerun,
            max_runs=args.max_runs,
            quiet=args.quiet,
        )
    )


def cmd_rpc(args: argparse.Namespace) -> int:
    from d2caf.rpc import RpcClient, RpcError, load_keys, load_public_key

    params: Any = None
    if args.params is not None:
        try:
            params = json.loads(_read_argument(args.params))
        except json.JSONDecodeError as exc:
            raise CliError(f"JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
        if not isinstance(params, list | dict):
            raise CliError("JSON: the parameters are an array or an object")
    if args.key is not None and args.server_key is None:
        raise CliError("--key: give --server-key too (the server's NAME.key)")
    server_key = None if args.server_key is None else load_public_key(args.server_key)
    client_keys = None if args.key is None else load_keys(args.key)
    if server_key is not None and client_keys is None:
        raise CliError("--server-key: give --key too (your NAME.key_secret)")
    with RpcClient(
        args.endpoint, server_key=server_key, client_keys=client_keys, timeout_s=args.timeout
    ) as client:
        try:
            result = client.call(args.method, params)
        except RpcError as exc:
            print(f"d2caf: error: {exc}", file=sys.stderr)
            return EXIT_ERROR
    print(json.dumps(result, indent=2))
    return 0


def cmd_keys(args: argparse.Namespace) -> int:
    from d2caf.rpc import load_public_key, make_keys

    public, secret = make_keys(args.name, args.dir)
    print(f"public key {public} ({load_public_key(public).decode()})")
    print(f"secret key {secret} (keep it; give the public key to the other side)")
    return 0


_FAULT_HELP = (
    "add a fault to the scenario's plan: key=value pairs, e.g. "
    "kind=restart,instance=reacq-1,at_s=1800,for_s=300 (kinds: restart kill partition drop "
    "duplicate reorder cut; see docs/running-a-squad.md); repeatable"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="d2caf", description="Collaborative autonomy for unmanned maritime squads."
    )
    parser.add_argument("--version", action="version", version=f"d2caf {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def with_spec(sub: argparse.ArgumentParser) -> argparse.ArgumentParser:
        sub.add_argument(
            "--spec",
            action="append",
            default=[],
            metavar="FILE",
            help="also load the messages of this spec file (repeatable)",
        )
        return sub

    spec = commands.add_parser("spec", help="message specs: list, show, check")
    spec_commands = spec.add_subparsers(dest="spec_command", required=True, metavar="SUBCOMMAND")
    listing = with_spec(
        spec_commands.add_parser("list", help="every message set and message with sizes")
    )
    listing.set_defaults(handler=cmd_spec_list)
    show = with_spec(
        spec_commands.add_parser("show", help="a message's fields, widths and fingerprint")
    )
    show.add_argument("message", help="<set>.<Name>, e.g. d2caf.Status")
    show.add_argument("--bits", action="store_true", help="draw the bit layout of an example value")
    show.set_defaults(handler=cmd_spec_show)
    check = spec_commands.add_parser("check", help="run the codec conformance kit on a spec file")
    check.add_argument("file")
    check.add_argument("--examples", type=int, default=200, help="hypothesis examples per property")
    check.add_argument(
        "--frames", type=int, default=10_000, help="random frames decoded per message"
    )
    check.set_defaults(handler=cmd_spec_check)

    run = commands.add_parser("run", help="run one instance in real time from its configuration")
    run.add_argument("config", help="the instance configuration (YAML)")
    run.add_argument("--duration", type=float, help="stop after this many seconds")
    run.set_defaults(handler=cmd_run)

    sim = commands.add_parser(
        "sim", help="run a simulated MCM mission (the default scenario unless one is given)"
    )
    sim.add_argument("scenario", nargs="?", help="a scenario YAML file")
    sim.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    sim.add_argument("--allocator", default="lalliance", help="allocators plugin key")
    sim.add_argument("--report", metavar="FILE.json", help="write the report here")
    sim.add_argument("--plot", metavar="FILE.png", help="draw tracks, contacts and tasks here")
    sim.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    sim.add_argument(
        "--pace", type=float, metavar="N", help="run at N times real time (default: flat out)"
    )
    sim.add_argument(
        "--topside",
        action="store_true",
        help="serve the web page of the running simulation (paced: --pace, default 10)",
    )
    sim.add_argument("--port", type=int, default=8080, help="web page port (with --topside)")
    sim.add_argument(
        "--fault", action="append", default=[], metavar="KEY=VALUE,...", help=_FAULT_HELP
    )
    sim.add_argument("--simulator", default="sitl", help=argparse.SUPPRESS)
    sim.set_defaults(handler=cmd_sim)

    sweep = commands.add_parser(
        "sweep", help="run a seeded scenario sweep on Dask: results table and plots"
    )
    sweep.add_argument("sweep", help="the sweep file (YAML)")
    sweep.add_argument(
        "--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask scheduler to run on"
    )
    sweep.add_argument(
        "--workers", type=int, metavar="N", help="local cluster processes (default: one per core)"
    )
    sweep.add_argument("--out", metavar="DIR", help="results directory (default: sweep-NAME)")
    sweep.add_argument("--resume", action="store_true", help="skip the runs recorded in --out")
    sweep.add_argument("--rerun", metavar="RUN_ID", help="re-run one recorded run alone, here")
    sweep.add_argument(
        "--max-runs", type=int, metavar="N", help="stop after N runs are recorded (--resume)"
    )
    sweep.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    sweep.add_argument("--sweeper", default="sitl", help=argparse.SUPPRESS)
    sweep.set_defaults(handler=cmd_sweep)

    squad = commands.add_parser(
        "squad", help="run a scenario as OS processes (broker, instances, stubs, world)"
    )
    squad.add_argument(
        "scenario", nargs="?", help="a scenario YAML file (default: the shipped one)"
    )
    squad.add_argument(
        "--time-scale", type=float, default=1.0, help="mission seconds per wall second"
    )
    squad.add_argument("--duration", type=float, help="mission seconds")
    squad.add_argument("--report", metavar="FILE.json", help="write the report here")
    squad.add_argument("--workdir", help="configs, SQLite stores, logs (default: a temp dir)")
    squad.add_argument("--restart", action="store_true", help="restart children that die")
    squad.add_argument(
        "--netns", action="store_true", help="run inside a loopback-only network namespace"
    )
    squad.add_argument(
        "--fault", action="append", default=[], metavar="KEY=VALUE,...", help=_FAULT_HELP
    )
    squad.set_defaults(handler=cmd_squad)

    topside = commands.add_parser(
        "topside", help="run a topside instance (no agent) and serve its web page"
    )
    topside.add_argument("config", help="the instance configuration (YAML), with no agents")
    topside.add_argument("--port", type=int, default=8080, help="web page port on 127.0.0.1")
    topside.add_argument("--duration", type=float, help="stop after this many seconds")
    topside.set_defaults(handler=cmd_topside)

    rpc = commands.add_parser("rpc", help="call the operator interface (JSON-RPC) of an instance")
    rpc.add_argument("method", help="e.g. instance.status, tasks.list, tasks.inject, rpc.methods")
    rpc.add_argument(
        "params",
        nargs="?",
        help="parameters: a JSON array or object, - for standard input, or @FILE",
    )
    rpc.add_argument("--endpoint", default="tcp://127.0.0.1:5580", help="the instance's rpc.bind")
    rpc.add_argument("--server-key", metavar="FILE", help="the server's public key (NAME.key)")
    rpc.add_argument("--key", metavar="FILE", help="your key pair (NAME.key_secret)")
    rpc.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer")
    rpc.set_defaults(handler=cmd_rpc)

    keys = commands.add_parser("keys", help="make a CURVE key pair for the operator interface")
    keys.add_argument("name", help="writes NAME.key (public) and NAME.key_secret")
    keys.add_argument("--dir", default=".", help="where to write them (default: here)")
    keys.set_defaults(handler=cmd_keys)

    encode = with_spec(commands.add_parser("encode", help="JSON -> hex"))
    encode.add_argument("message")
    encode.add_argument("json", help="a JSON object, - for standard input, or @FILE")
    encode.set_defaults(handler=cmd_encode)
    decode = with_spec(commands.add_parser("decode", help="hex -> JSON"))
    decode.add_argument("message")
    decode.add_argument("hex", help="hex text, - for standard input, or @FILE")
    decode.add_argument("--compact", action="store_true", help="one line of JSON")
    decode.set_defaults(handler=cmd_decode)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result: Any = args.handler(args)
    except D2cafError as exc:
        print(f"d2caf: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except BrokenPipeError:  # e.g. `d2caf spec list | head`
        return 0
    return int(result)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
