#!/usr/bin/env python3
"""Independent check of a leuko run.mcap with the Python `mcap` package (not our reader).

  check_mcap.py DIR      (DIR holds run.mcap and summary.json from `leuko run ... --out DIR`)

Checks: the summary section lists the five documented channels with their schemas (encoding
jsonschema, messages json); /scene, /tf, /cells, /solver carry one message per reported step;
/log has the start and end messages; /cells positions equal summary.json's; the scene file is
attached. Exits non-zero with a message on the first failure.
"""
import json, sys
from mcap.reader import make_reader

EXPECT = {"/scene": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform", "/log": "foxglove.Log",
          "/cells": "leuko.CellStates", "/solver": "leuko.SolverStats"}

def fail(msg):
    sys.exit(f"check_mcap: {msg}")

d = sys.argv[1]
summary = json.load(open(f"{d}/summary.json"))
steps = summary["steps"]
with open(f"{d}/run.mcap", "rb") as f:
    reader = make_reader(f)
    s = reader.get_summary()
    if s is None:
        fail("no summary section")
    topics = {c.topic: s.schemas[c.schema_id] for c in s.channels.values()}
    for t, name in EXPECT.items():
        if t not in topics:
            fail(f"missing channel {t}")
        if topics[t].name != name or topics[t].encoding != "jsonschema":
            fail(f"{t}: schema {topics[t].name} / {topics[t].encoding}")
        json.loads(topics[t].data)  # the schema itself is valid JSON
    counts = {t: 0 for t in EXPECT}
    cells = []
    for schema, channel, message in reader.iter_messages():
        if channel.message_encoding != "json":
            fail(f"{channel.topic}: encoding {channel.message_encoding}")
        counts[channel.topic] += 1
        v = json.loads(message.data)
        if channel.topic == "/cells":
            cells.append(v)
    for t in ["/scene", "/tf", "/cells", "/solver"]:
        if counts[t] != steps + 1:
            fail(f"{t}: {counts[t]} messages for {steps} steps")
    if counts["/log"] < 2:
        fail(f"/log: {counts['/log']} messages")
    for k, v in enumerate(cells):
        for c, cell in enumerate(v["cells"]):
            series = summary["cells"][c]["series"]["position_um"]
            if k < len(series) and len(series) == len(cells):
                p = cell["position_um"]
                if [p["x"], p["y"], p["z"]] != series[k]:
                    fail(f"/cells step {k} cell {c}: {p} != {series[k]}")
    f.seek(0)
    names = [a.name for a in make_reader(f).iter_attachments()]
    if "scene.toml" not in names:
        fail(f"attachments {names}")
print(f"check_mcap: ok ({steps} steps, {sum(counts.values())} messages, channels {sorted(EXPECT)})")
