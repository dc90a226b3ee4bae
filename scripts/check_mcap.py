"""Opens a `grasp record` MCAP file with the Python `mcap` reader (an independent
implementation of the format) and checks what Foxglove and Rerun rely on:

- the summary (statistics, channels, schemas) is readable;
- every camera has a raw header channel and a foxglove.RawImage channel whose messages
  pair one to one by sequence, and each image's protobuf fields (width, height, step,
  encoding, data) agree with the raw FrameHeader;
- poses are on /tf as foxglove.FrameTransforms;
- every raw channel's messages have the size its schema declares.

Usage: check_mcap.py FILE.mcap [--cameras]   (exit status 0 when everything holds;
--cameras: the head's camera frames must be on /tf too)
"""

import struct
import sys

from mcap.reader import make_reader


def varint(buf, i):
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def protobuf_fields(buf):
    """Top-level fields of a protobuf message: {field number: [values]}."""
    out, i = {}, 0
    while i < len(buf):
        key, i = varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            v, i = varint(buf, i)
        elif wire == 1:
            v, i = buf[i:i + 8], i + 8
        elif wire == 2:
            n, i = varint(buf, i)
            v, i = buf[i:i + n], i + n
        elif wire == 5:
            v, i = struct.unpack_from("<I", buf, i)[0], i + 4
        else:
            raise ValueError(f"unexpected wire type {wire}")
        out.setdefault(field, []).append(v)
    return out


def main(path):
    problems = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            sys.exit(f"{path}: no summary section")
        channels = summary.channels
        schemas = summary.schemas
        by_topic = {c.topic: c for c in channels.values()}
        sizes = {}
        for c in channels.values():
            s = schemas.get(c.schema_id)
            if c.message_encoding == "stereograsp-reprc":
                text = s.data.decode()
                sizes[c.id] = int(text.split("size=")[1].split()[0])
        cams = [t for t in by_topic if t.startswith("stereograsp/camera/")]
        if not cams:
            problems.append("no camera channels")
        headers, images, counts, tf, camera_tf = {}, {}, {}, 0, 0
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.id in sizes and len(message.data) != sizes[channel.id]:
                problems.append(f"{channel.topic}: {len(message.data)} B, schema says {sizes[channel.id]}")
            if channel.topic in cams:
                seq, cap, pub, w, h, stride, fmt, cam = struct.unpack_from("<QQQIIIII", message.data)
                headers[(channel.topic, message.sequence)] = (w, h, stride, fmt)
            elif "stereograsp.frame_of" in channel.metadata:
                if schema.name != "foxglove.RawImage" or schema.encoding != "protobuf":
                    problems.append(f"{channel.topic}: schema {schema.name}/{schema.encoding}")
                images[(channel.metadata["stereograsp.frame_of"], message.sequence)] = protobuf_fields(message.data)
            elif channel.topic == "/tf":
                if schema.name != "foxglove.FrameTransforms":
                    problems.append(f"/tf schema {schema.name}")
                tf += 1
                camera_tf += b"camera_left" in message.data
        if set(headers) != set(images):
            problems.append(f"{len(headers)} frame headers vs {len(images)} images, unpaired: "
                            f"{sorted(set(headers) ^ set(images))[:5]}")
        for key, (w, h, stride, fmt) in headers.items():
            img = images.get(key)
            if img is None:
                continue
            # foxglove.RawImage: 2 width, 3 height (fixed32), 4 encoding, 5 step, 6 data.
            got = (img[2][0], img[3][0], img[5][0], img[4][0].decode(), len(img[6][0]))
            want = (w, h, stride, "rgb8" if fmt == 1 else "mono8", stride * h)
            if got != want:
                problems.append(f"{key}: image fields {got}, header says {want}")
                break
        if tf == 0:
            problems.append("no /tf transforms (poses)")
        if "--cameras" in sys.argv and camera_tf == 0:
            problems.append("no world -> camera_left transform on /tf (recorded with --head-config?)")
        if "--cameras" in sys.argv:
            for side in ("left", "right"):
                c = by_topic.get(f"/camera/{side}/calibration")
                if c is None or schemas[c.schema_id].name != "foxglove.CameraCalibration":
                    problems.append(f"no foxglove.CameraCalibration on /camera/{side}/calibration")
                elif counts.get(c.topic, 0) == 0:
                    problems.append(f"/camera/{side}/calibration has no messages")
    print(f"check_mcap: {path}: {summary.statistics.message_count} messages, "
          f"{len(channels)} channels, {len(headers)} frames, {tf} transform messages "
          f"({camera_tf} with the cameras)")
    for t in sorted(counts):
        print(f"  {t}: {counts[t]}")
    if problems:
        for p in problems:
            print(f"check_mcap: PROBLEM: {p}", file=sys.stderr)
        sys.exit(1)
    print("check_mcap: ok")


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3) or (len(sys.argv) == 3 and sys.argv[2] != "--cameras"):
        sys.exit(__doc__)
    main(sys.argv[1])
