#!/usr/bin/env python3
"""Independent reader of shearband MCAP logs, using Python's `mcap` package.

Usage: read_mcap.py PATH...   (a PATH that is a directory means every *.mcap under it)

A second implementation catches what the Rust writer and reader could agree on
wrongly. For each file: opens it with mcap.reader.make_reader, checks that it
has a summary with chunk indexes, iterates every message, checks the schema
encoding is jsonschema and the message encoding json, decodes each message with
json.loads and, when the `jsonschema` package is importable, validates it
against its channel's schema. Prints one line per file and exits non-zero on
any failure, or when no file or no message was found.
"""

import json
import sys
from pathlib import Path

try:
    from mcap.reader import make_reader
except ImportError:
    sys.exit("read_mcap.py: the Python mcap package is missing (pip install mcap)")

try:
    import jsonschema
except ImportError:
    jsonschema = None


def mcap_files(args):
    files = []
    for arg in args:
        p = Path(arg)
        if p.is_dir():
            files.extend(sorted(q for q in p.rglob("*.mcap") if q.is_file()))
        else:
            files.append(p)
    return files


def check_file(path):
    """Returns (message count, messages per topic); raises on any problem."""
    validators = {}
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("no summary section")
        if not summary.chunk_indexes:
            raise ValueError("summary has no chunk indexes")
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            where = f"{channel.topic} sequence {message.sequence}"
            if schema is None:
                raise ValueError(f"{where}: channel has no schema")
            if schema.encoding != "jsonschema":
                raise ValueError(f"{where}: schema encoding {schema.encoding!r}, not 'jsonschema'")
            if channel.message_encoding != "json":
                raise ValueError(
                    f"{where}: message encoding {channel.message_encoding!r}, not 'json'"
                )
            try:
                value = json.loads(message.data)
            except ValueError as e:
                raise ValueError(f"{where}: message is not JSON: {e}") from e
            if jsonschema is not None:
                if schema.id not in validators:
                    spec = json.loads(schema.data)
                    cls = jsonschema.validators.validator_for(
                        spec, default=jsonschema.Draft202012Validator
                    )
                    cls.check_schema(spec)
                    validators[schema.id] = cls(spec)
                errors = list(validators[schema.id].iter_errors(value))
                if errors:
                    raise ValueError(f"{where}: not a valid {schema.name}: {errors[0].message}")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    total = sum(counts.values())
    if total == 0:
        raise ValueError("no messages")
    return total, counts


def main(argv):
    if not argv:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    files = mcap_files(argv)
    if not files:
        print(f"read_mcap.py: no .mcap file found in {' '.join(argv)}", file=sys.stderr)
        return 1
    failed = 0
    for path in files:
        try:
            total, counts = check_file(path)
        except Exception as e:  # any failure of any file is reported, then the next file
            print(f"{path}: FAILED: {type(e).__name__}: {e}", file=sys.stderr)
            failed += 1
            continue
        topics = ", ".join(f"{t} ({n})" for t, n in sorted(counts.items()))
        checked = "schema-validated" if jsonschema is not None else "JSON-decoded"
        print(f"{path}: {total} messages, topics {topics}; {checked}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
