"""Compares this package's wire types and bus settings with the Rust ones.

``tests/tests/python.rs`` prints the Rust side as JSON (sizes, alignments and field offsets
from ``size_of``/``align_of``/``offset_of!``, iceoryx2 type names, service names, limits,
event ids, command codes) and runs ``python3 -m granular_bus.layout check -`` on it; any difference
fails the test, so a change of a wire type cannot silently break Python. ``open`` opens every
service with this package's settings on a prefix where Rust created them (or creates them
for Rust to open): iceoryx2 itself then checks types, layouts and limits across languages.
"""

import ctypes
import json
import sys

from . import bus, wire
from .control import _PARAMS

__all__ = ["python_layout", "compare", "main"]


def _type_layout(structure) -> dict:
    return {
        "type_name": structure.type_name(),
        "size": ctypes.sizeof(structure),
        "align": ctypes.alignment(structure),
        "fields": [
            {
                "name": name,
                "offset": getattr(structure, name).offset,
                "size": getattr(structure, name).size,
            }
            for name, _ in structure._fields_
        ],
    }


def python_layout() -> dict:
    """This package's side, in the shape the Rust test prints."""
    n = bus.names
    e = bus.events
    return {
        "types": {t.__name__: _type_layout(t) for t in wire.WIRE_TYPES},
        "bus": {
            "names": {
                "states": n.STATES,
                "rotation": n.ROTATION,
                "scene": n.SCENE,
                "scene_json": n.SCENE_JSON,
                "control": n.CONTROL,
                "results": n.RESULTS,
                "wake": n.WAKE,
                "run_end": n.RUN_END,
            },
            "events": {
                "samples": e.SAMPLES,
                "publisher_created": e.PUBLISHER_CREATED,
                "publisher_dropped": e.PUBLISHER_DROPPED,
                "publisher_dead": e.PUBLISHER_DEAD,
                "end_of_run": e.END_OF_RUN,
            },
            "prefix_env": bus.PREFIX_ENV,
            "default_prefix": bus.DEFAULT_PREFIX,
            "max_state_subscribers": bus.MAX_STATE_SUBSCRIBERS,
            "max_nodes": bus.MAX_NODES,
            "subscriber_queue_bytes": bus.SUBSCRIBER_QUEUE_BYTES,
            "state_queue_len": {
                str(k): bus.state_queue_len(k) for k in (0, 1, 200, 10_000, 100_000, 1_000_000)
            },
            "scene_json_format": bus.SCENE_JSON_FORMAT,
        },
        "report_valid": dict(wire.ReportValid.BITS),
        "control": {
            "reason_len": wire.REASON_LEN,
            "commands": {c.label: int(c) for c in wire.Command},
            "reply_status": {s.name.lower(): int(s) for s in wire.ReplyStatus},
            "run_state": {s.name.lower(): int(s) for s in wire.RunState},
            "params": {
                symbol: {"command": int(c), "unit": unit, "allowed": allowed}
                for c, (symbol, unit, _, allowed) in _PARAMS.items()
            },
        },
    }


def compare(rust, python, path: str = "") -> list:
    """Every difference between two layout documents, as ``path: rust ... python ...``."""
    out = []
    if isinstance(rust, dict) and isinstance(python, dict):
        for key in sorted(set(rust) | set(python)):
            where = f"{path}.{key}" if path else key
            if key not in python:
                out.append(f"{where}: in Rust ({json.dumps(rust[key])}) but not in Python")
            elif key not in rust:
                out.append(f"{where}: in Python ({json.dumps(python[key])}) but not in Rust")
            else:
                out.extend(compare(rust[key], python[key], where))
    elif isinstance(rust, list) and isinstance(python, list):
        if len(rust) != len(python):
            out.append(f"{path}: Rust has {len(rust)} entries, Python {len(python)}")
        for i, (r, p) in enumerate(zip(rust, python)):
            out.extend(compare(r, p, f"{path}[{i}]"))
    elif rust != python:
        out.append(f"{path}: Rust {json.dumps(rust)}, Python {json.dumps(python)}")
    return out


def _check(source: str) -> int:
    text = sys.stdin.read() if source == "-" else open(source).read()
    rust = json.loads(text)
    differences = compare(rust, python_layout())
    for d in differences:
        print(f"layout mismatch: {d}")
    if differences:
        print(
            f"{len(differences)} difference(s) between msgs (Rust) and granular_bus (Python):"
            " update python/granular_bus to match msgs/src"
        )
        return 1
    types = rust.get("types", {})
    fields = sum(len(t.get("fields", [])) for t in types.values())
    print(f"layout: {len(types)} wire types, {fields} fields and the bus settings agree")
    return 0


def _open(prefix: str, particle_count: int, hold: bool) -> int:
    with bus.Bus(prefix, node_name="layout-check") as b:
        try:
            opened = b.open_every_service(particle_count)
        except bus.BusError as e:
            print(f"layout mismatch: {e}")
            return 1
        print(f"opened {len(opened)} services: {', '.join(opened)}", flush=True)
        if hold:
            print("ready", flush=True)
            sys.stdin.read()  # keep the services until the caller closes our stdin
    return 0


USAGE = """usage: python3 -m granular_bus.layout check RUST_LAYOUT.json|-
       python3 -m granular_bus.layout open PREFIX PARTICLE_COUNT [--hold]"""


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) == 2 and argv[0] == "check":
        return _check(argv[1])
    if len(argv) in (3, 4) and argv[0] == "open" and argv[2].isdigit():
        if len(argv) == 4 and argv[3] != "--hold":
            print(USAGE, file=sys.stderr)
            return 2
        return _open(argv[1], int(argv[2]), len(argv) == 4)
    print(USAGE, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
