#!/usr/bin/env python3
"""Writes the glTF test meshes in this folder (standard library only; rerun to regenerate).

- spot.glb: Keenan Crane's Spot (spot.obj, CC0) as a binary glTF 2.0 file: the same
  vertices in the same order, faces fan-triangulated like tobj does, float32 positions,
  uint32 indices, one node with no transform. Loading spot.glb and spot.obj must give
  the same triangles.
- quad.gltf: a 1 m x 1 m square in the xy plane (two triangles) with its buffer embedded
  as a base64 data URI, on a node translated by [0, 0, 0.5]: the loader must apply node
  transforms.
"""
import base64
import json
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))


def read_obj(path):
    verts, tris = [], []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                verts.append(tuple(float(x) for x in parts[1:4]))
            elif parts[0] == "f":
                idx = [int(p.split("/")[0]) - 1 for p in parts[1:]]
                for k in range(1, len(idx) - 1):
                    tris.append((idx[0], idx[k], idx[k + 1]))
    return verts, tris


def gltf_doc(verts, tris, uri=None, translation=None):
    pos = b"".join(struct.pack("<3f", *v) for v in verts)
    ind = b"".join(struct.pack("<3I", *t) for t in tris)
    data = pos + ind
    lo = [min(v[i] for v in verts) for i in range(3)]
    hi = [max(v[i] for v in verts) for i in range(3)]
    # Recompute the float32-rounded bounds, as validators compare them exactly.
    lo = [struct.unpack("<f", struct.pack("<f", x))[0] for x in lo]
    hi = [struct.unpack("<f", struct.pack("<f", x))[0] for x in hi]
    buffer = {"byteLength": len(data)}
    if uri is not None:
        buffer["uri"] = uri(data)
    node = {"mesh": 0}
    if translation is not None:
        node["translation"] = translation
    doc = {
        "asset": {"version": "2.0", "generator": "nlos scenes/meshes/make_gltf.py"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [node],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "mode": 4}]}],
        "buffers": [buffer],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": len(pos), "target": 34962},
            {"buffer": 0, "byteOffset": len(pos), "byteLength": len(ind), "target": 34963},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(verts), "type": "VEC3", "min": lo, "max": hi},
            {"bufferView": 1, "componentType": 5125, "count": 3 * len(tris), "type": "SCALAR"},
        ],
    }
    return doc, data


def write_glb(path, doc, data):
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    data += b"\0" * (-len(data) % 4)
    total = 12 + 8 + len(js) + 8 + len(data)
    with open(path, "wb") as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<I4s", len(js), b"JSON") + js)
        f.write(struct.pack("<I4s", len(data), b"BIN\0") + data)


def main():
    verts, tris = read_obj(os.path.join(HERE, "spot.obj"))
    doc, data = gltf_doc(verts, tris)
    write_glb(os.path.join(HERE, "spot.glb"), doc, data)

    quad_v = [(-0.5, -0.5, 0.0), (0.5, -0.5, 0.0), (0.5, 0.5, 0.0), (-0.5, 0.5, 0.0)]
    quad_t = [(0, 1, 2), (0, 2, 3)]
    uri = lambda d: "data:application/octet-stream;base64," + base64.b64encode(d).decode()
    doc, _ = gltf_doc(quad_v, quad_t, uri=uri, translation=[0.0, 0.0, 0.5])
    with open(os.path.join(HERE, "quad.gltf"), "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
