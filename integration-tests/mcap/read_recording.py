"""Reads an afsmc recording.mcap with the Python `mcap` reader, as a user's own tools
would, and checks every message against its channel's JSON schema.

    python3 read_recording.py RECORDING.mcap

Prints one JSON object on stdout: the header's profile, the schemas' names, per topic the
number of messages, the first and last log time (ns since the UNIX epoch) and whether log
times never decrease, and the messages that failed their schema (none, when all is well).
Exits 1 when a message is not JSON or does not validate, 0 otherwise.
"""

import json
import sys

import jsonschema
from mcap.reader import make_reader


def main(path):
    validators = {}
    topics = {}
    invalid = []
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is None or schema.encoding != "jsonschema":
                invalid.append({"topic": channel.topic, "why": "no JSON schema"})
                continue
            if schema.id not in validators:
                document = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(document)
                validators[schema.id] = (schema.name, jsonschema.Draft202012Validator(document))
            name, validator = validators[schema.id]
            try:
                value = json.loads(message.data)
            except ValueError as e:
                invalid.append({"topic": channel.topic, "sequence": message.sequence, "why": str(e)})
                continue
            errors = [e.message for e in validator.iter_errors(value)]
            if errors:
                invalid.append(
                    {"topic": channel.topic, "sequence": message.sequence, "why": errors[:3]}
                )
            t = topics.setdefault(
                channel.topic,
                {"schema": name, "messages": 0, "first_log_time": message.log_time,
                 "last_log_time": message.log_time, "log_times_increase": True},
            )
            t["messages"] += 1
            if message.log_time < t["last_log_time"]:
                t["log_times_increase"] = False
            t["last_log_time"] = message.log_time
    print(json.dumps({"profile": header.profile, "topics": topics, "invalid": invalid[:20],
                      "invalid_count": len(invalid)}))
    return 1 if invalid else 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: read_recording.py RECORDING.mcap")
    sys.exit(main(sys.argv[1]))
