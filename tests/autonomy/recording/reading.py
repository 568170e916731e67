"""Reading a recording back: the MCAP reader and its protobuf decoder, as viewers read it."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def read_mcap(path: Path) -> tuple[dict[str, str], list[tuple[str, int, object]]]:
    """(topic -> schema name, [(topic, log_time ns, decoded message)] in file order)."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name
                   for c in summary.channels.values()}
        factory, decoders, out = DecoderFactory(), {}, []
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                decoded = json.loads(msg.data)
            else:
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                decoded = decoders[channel.id](msg.data)
            out.append((channel.topic, msg.log_time, decoded))
    return schemas, out
